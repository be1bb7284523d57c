//! Per-frame predictions (`HmmLfm::predict_outputs`) and restricted models, against
//! independent truth: the one-segment GP predictor, an explicit joint Gaussian of a whole
//! trajectory, the marginal density of a block of `K_yy`, and calibration on sampled data.

#![allow(clippy::needless_range_loop)]

use crate::common;

use common::thesis::generating_model;
use faer::Mat;
use lfm_kernel::emission::StartDist;
use lfm_kernel::{
    Cholesky, FirstPoint, HmmLfm, LfmEmission, LfmError, LfmParams, LfmState, NoiseVar, Trajectory,
    kyy_grid,
};

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs())),
        "{what}: {a} vs {b}"
    );
}

/// One state, two outputs, three sample locations, a learned start, input scale 2.
fn tiny_model() -> HmmLfm {
    let params =
        LfmParams::from_flat(vec![2.0, 1.0], vec![1.5, 2.0], vec![1.0, 0.8], vec![0.7]).unwrap();
    let mut st = LfmState::new(params, NoiseVar::new(vec![0.01, 0.02]).unwrap());
    st.start = Some(StartDist {
        mean: vec![0.3, -0.2],
        var: vec![0.05, 0.04],
    });
    let em = LfmEmission::new(vec![0.5, 1.0, 1.5], FirstPoint::Condition, vec![st]).unwrap();
    HmmLfm::from_parts(
        vec!["a".into(), "b".into()],
        2.0,
        vec![1.0],
        &[vec![1.0]],
        em,
    )
    .unwrap()
}

/// The Gaussian conditional of the entries `free` given the entries `obs` = `values` under
/// `N(mean, cov)`, by explicit matrices.
fn conditional(
    mean: &[f64],
    cov: &Mat<f64>,
    obs: &[usize],
    values: &[f64],
    free: &[usize],
) -> (Vec<f64>, Vec<f64>) {
    let koo = Mat::<f64>::from_fn(obs.len(), obs.len(), |a, b| cov[(obs[a], obs[b])]);
    let chol = Cholesky::new(koo.as_ref()).unwrap();
    let dev: Vec<f64> = obs.iter().zip(values).map(|(&i, v)| v - mean[i]).collect();
    let alpha = chol.solve(faer::MatRef::from_column_major_slice(&dev, dev.len(), 1));
    let kio = Mat::<f64>::from_fn(obs.len(), free.len(), |a, b| cov[(obs[a], free[b])]);
    let w = chol.solve(kio.as_ref());
    let m = free
        .iter()
        .enumerate()
        .map(|(b, &f)| {
            mean[f]
                + (0..obs.len())
                    .map(|a| kio[(a, b)] * alpha[(a, 0)])
                    .sum::<f64>()
        })
        .collect();
    let v = free
        .iter()
        .enumerate()
        .map(|(b, &f)| cov[(f, f)] - (0..obs.len()).map(|a| kio[(a, b)] * w[(a, b)]).sum::<f64>())
        .collect();
    (m, v)
}

#[test]
fn a_missing_output_is_predicted_as_the_joint_gaussian_of_the_whole_trajectory_says() {
    let model = tiny_model();
    let c = model.input_scale();
    let d = 2;
    let y = Trajectory::new(d, vec![0.7, -0.3, 0.9, -0.1, 1.4, 0.2, 1.1, 0.5, 0.8, 0.4]).unwrap();
    let p = model.predict_outputs(&y, &[1]).unwrap();
    assert_eq!(p.n_frames(), 5);
    assert_eq!(p.states, vec![0; 5]);

    // the joint Gaussian of every frame (model units)
    let (mean_y, cov_y) = tiny_joint(&model);
    let obs: Vec<usize> = (0..5).map(|f| f * d).collect();
    let values: Vec<f64> = (0..5).map(|f| y.frame(f)[0] / c).collect();
    let free: Vec<usize> = (0..5).map(|f| f * d + 1).collect();
    let (m, v) = conditional(&mean_y, &cov_y, &obs, &values, &free);
    for f in 0..5 {
        close(
            p.mean_at(f, 1),
            c * m[f],
            1e-10,
            &format!("mean of frame {f}"),
        );
        close(
            p.sd_at(f, 1).powi(2),
            c * c * v[f],
            1e-10,
            &format!("variance of frame {f}"),
        );
    }
    // the noise-free variance leaves out the frame's own noise
    for f in 1..5 {
        close(
            p.sd[f * d + 1].powi(2) - p.sd_noise_free[f * d + 1].powi(2),
            c * c * 0.02,
            1e-10,
            "noise share",
        );
    }
}

/// The joint Gaussian (model units) of every frame of a 5-frame trajectory of
/// [`tiny_model`]: the first frame from the learned start, then each segment's residual
/// after its first sample from its conditional given the first (`mean`, `cov`, frame-major).
fn tiny_joint(model: &HmmLfm) -> (Vec<f64>, Mat<f64>) {
    let (d, s) = (2, 3);
    let st = &model.emission().states()[0];
    let kyy = kyy_grid(&st.params, &st.noise, &[0.5, 1.0, 1.5]).unwrap();
    let rest: Vec<usize> = (d..s * d).collect();
    let k00 = Mat::<f64>::from_fn(d, d, |a, b| kyy[(a, b)]);
    let c00 = Cholesky::new(k00.as_ref()).unwrap();
    let k0r = Mat::<f64>::from_fn(d, rest.len(), |a, b| kyy[(a, rest[b])]);
    let w = c00.solve(k0r.as_ref());
    let kc = Mat::<f64>::from_fn(rest.len(), rest.len(), |a, b| {
        kyy[(rest[a], rest[b])] - (0..d).map(|i| k0r[(i, a)] * w[(i, b)]).sum::<f64>()
    });
    let n_lat = d + 2 * rest.len();
    let mut cov_lat = Mat::<f64>::zeros(n_lat, n_lat);
    let start = st.start.as_ref().unwrap();
    for o in 0..d {
        cov_lat[(o, o)] = start.var[o];
    }
    for blk in 0..2 {
        let o0 = d + blk * rest.len();
        for a in 0..rest.len() {
            for b in 0..rest.len() {
                cov_lat[(o0 + a, o0 + b)] = kc[(a, b)];
            }
        }
    }
    let mut mean_lat = vec![0.0; n_lat];
    mean_lat[..d].copy_from_slice(&start.mean);
    let mut map = Mat::<f64>::zeros(5 * d, n_lat);
    for f in 0..5 {
        for o in 0..d {
            let row = f * d + o;
            map[(row, o)] = 1.0;
            let (i1, i2) = (f.min(2), f.saturating_sub(2));
            if i1 >= 1 {
                map[(row, d + (i1 - 1) * d + o)] = 1.0;
            }
            if i2 >= 1 {
                map[(row, d + rest.len() + (i2 - 1) * d + o)] = 1.0;
            }
        }
    }
    let mean = (0..5 * d)
        .map(|r| (0..n_lat).map(|j| map[(r, j)] * mean_lat[j]).sum())
        .collect();
    (mean, &map * &cov_lat * map.transpose())
}

/// Missing values away from segment boundaries: the log-likelihood is the marginal density
/// of the observed values under the joint Gaussian of the whole trajectory (user units), and
/// the predictions of the missing values are its conditional.
#[test]
fn missing_values_are_the_marginal_and_conditional_of_the_joint_gaussian() {
    let model = tiny_model();
    let c = model.input_scale();
    let d = 2;
    let nan = f64::NAN;
    let y = Trajectory::new(d, vec![0.7, -0.3, nan, -0.1, 1.4, 0.2, 1.1, nan, 0.8, 0.4]).unwrap();
    let (mean, cov) = tiny_joint(&model);
    let obs: Vec<usize> = (0..5 * d).filter(|&j| !y.as_slice()[j].is_nan()).collect();
    let free = vec![2, 7];
    let values: Vec<f64> = obs.iter().map(|&j| y.as_slice()[j] / c).collect();
    let koo = Mat::<f64>::from_fn(obs.len(), obs.len(), |a, b| cov[(obs[a], obs[b])]);
    let dev: Vec<f64> = obs.iter().zip(&values).map(|(&j, v)| v - mean[j]).collect();
    let want = Cholesky::new(koo.as_ref())
        .unwrap()
        .log_density(&dev)
        .unwrap()
        - obs.len() as f64 * c.ln();
    let got = model.score(&y).unwrap();
    close(got, want, 1e-11, "log-likelihood with missing values");
    let details = model.score_details(&y).unwrap();
    assert_eq!(details.n_values, obs.len());
    let p = model.predict_outputs(&y, &[]).unwrap();
    let (m, v) = conditional(&mean, &cov, &obs, &values, &free);
    for (a, &j) in free.iter().enumerate() {
        close(p.mean[j], c * m[a], 1e-10, &format!("mean of entry {j}"));
        close(
            p.sd[j].powi(2),
            c * c * v[a],
            1e-10,
            &format!("variance of entry {j}"),
        );
    }
}

/// Every segment of `seg` (fixed or variable length) is predicted in `p` as the one-segment GP
/// predictor `HmmLfm::predict` on its sample locations says, given its first sample and every
/// later value; a boundary frame by the later segment.
fn each_segment_is_the_one_segment_prediction(
    truth: &HmmLfm,
    y: &Trajectory,
    p: &lfm_kernel::OutputPrediction,
    seg: &lfm_kernel::Segmentation,
) {
    let chi = truth.emission().sample_locations().to_vec();
    let d = y.n_outputs();
    for (n, &k) in seg.states.iter().enumerate() {
        let (f0, len) = (
            seg.start_frames[n],
            seg.end_frames[n] - seg.start_frames[n] + 1,
        );
        let start = y.frame(f0).to_vec();
        let mut obs = Vec::new();
        for (i, &t) in chi[..len].iter().enumerate().skip(1) {
            for o in 0..d {
                obs.push((t, o, y.frame(f0 + i)[o]));
            }
        }
        let (mean, var) = truth.predict(k, &start, &obs, &chi[..len]).unwrap();
        let last = if n + 1 == seg.states.len() {
            len
        } else {
            len - 1
        };
        for i in 0..last {
            assert_eq!(p.states[f0 + i], k);
            for o in 0..d {
                let j = (f0 + i) * d + o;
                close(p.mean[j], mean[i * d + o], 1e-9, "mean");
                close(p.sd_noise_free[j].powi(2), var[i * d + o], 1e-9, "variance");
                let noise = truth.emission().states()[k].noise.as_slice()[o];
                close(
                    p.sd[j].powi(2),
                    var[i * d + o] + noise,
                    1e-9,
                    "observation variance",
                );
            }
        }
    }
}

#[test]
fn with_every_output_observed_each_segment_is_the_one_segment_gp_prediction() {
    let truth = generating_model();
    let (y, z) = truth.sample(4, 5).unwrap();
    let p = truth.predict_outputs(&y, &[]).unwrap();
    let seg = truth.segment(&y).unwrap();
    assert_eq!(p.segment_states, seg.states);
    assert_eq!(p.log_probability, seg.log_probability);
    assert!(z.iter().zip(&seg.states).filter(|(a, b)| a == b).count() >= 3);
    each_segment_is_the_one_segment_prediction(&truth, &y, &p, &seg);
}

/// With variable-length segments each segment of the Viterbi segmentation is the one-segment
/// GP prediction on its first sample locations.
#[test]
fn variable_length_segments_are_predicted_on_their_leading_sample_locations() {
    let fixed = generating_model();
    let truth = fixed
        .clone()
        .with_durations(lfm_kernel::semi::Durations::uniform(3, 8, 20).unwrap())
        .unwrap();
    let (y, segs) = truth.sample_segments(6, 9).unwrap();
    let p = truth.predict_outputs(&y, &[]).unwrap();
    let seg = truth.segment(&y).unwrap();
    assert_eq!(p.segment_states, seg.states);
    assert_eq!(p.segment_starts, seg.start_frames);
    assert_eq!(p.log_probability, seg.log_probability);
    assert_eq!(p.n_frames(), seg.end_frames.last().unwrap() + 1);
    let lengths: Vec<usize> = seg
        .start_frames
        .iter()
        .zip(&seg.end_frames)
        .map(|(a, b)| b - a + 1)
        .collect();
    assert!(
        lengths.iter().any(|&l| l != lengths[0]),
        "segments of one length only: {lengths:?} (sampled {segs:?})"
    );
    each_segment_is_the_one_segment_prediction(&truth, &y, &p, &seg);
}

/// With variable-length segments and missing values inside segments, each segment is
/// predicted as a one-state fixed-length model of its length predicts it alone (the
/// fixed-length predictions are tested against joint Gaussians above).
#[test]
fn variable_length_segments_with_missing_values_are_predicted_segment_by_segment() {
    let fixed = generating_model();
    let chi = fixed.emission().sample_locations().to_vec();
    let one_state = |locations: &[f64]| {
        let mut st = fixed.emission().states()[1].clone();
        st.start = None;
        let em = LfmEmission::new(locations.to_vec(), FirstPoint::Condition, vec![st]).unwrap();
        HmmLfm::from_parts(fixed.outputs().to_vec(), 1.5, vec![1.0], &[vec![1.0]], em).unwrap()
    };
    let semi = one_state(&chi)
        .with_durations(lfm_kernel::semi::Durations::uniform(1, 8, 20).unwrap())
        .unwrap();
    let (y, _) = semi.sample_segments(6, 4).unwrap();
    let d = 4;
    let mut v = y.as_slice().to_vec();
    for (i, x) in v.iter_mut().enumerate() {
        if i > d && (i * 31) % 11 == 0 {
            *x = f64::NAN;
        }
    }
    let holed = Trajectory::new(d, v).unwrap();
    let p = semi.predict_outputs(&holed, &[]).unwrap();
    let seg = semi.segment(&holed).unwrap();
    let mut compared = 0;
    for (n, (&b, &e)) in seg.start_frames.iter().zip(&seg.end_frames).enumerate() {
        if holed.frame(b).iter().any(|x| x.is_nan()) {
            continue; // a missing first value is measured from before the segment
        }
        let len = e - b + 1;
        let slice = Trajectory::new(d, holed.as_slice()[b * d..(e + 1) * d].to_vec()).unwrap();
        let alone = one_state(&chi[..len]).predict_outputs(&slice, &[]).unwrap();
        let last = if n + 1 == seg.states.len() {
            len
        } else {
            len - 1
        };
        for i in 0..last {
            for o in 0..d {
                close(p.mean_at(b + i, o), alone.mean_at(i, o), 1e-9, "mean");
                close(p.sd_at(b + i, o), alone.sd_at(i, o), 1e-9, "sd");
            }
        }
        compared += 1;
    }
    assert!(compared >= 3, "{compared} of {} segments", seg.states.len());
    // a whole output missing: predicted for every frame, its spread growing from the start
    let q = semi.predict_outputs(&holed, &[2]).unwrap();
    assert!((0..q.n_frames()).all(|f| q.sd_at(f, 2).is_finite()));
}

#[test]
fn a_restricted_model_is_the_marginal_of_its_outputs() {
    let truth = generating_model();
    let (y, _) = truth.sample(3, 2).unwrap();
    let y = &y;
    let keep = [2, 0];
    let sub = truth.restrict_outputs(&keep).unwrap();
    assert_eq!(
        sub.outputs(),
        &[truth.outputs()[2].clone(), truth.outputs()[0].clone()]
    );
    let data: Vec<f64> = (0..y.n_frames())
        .flat_map(|f| keep.iter().map(move |&o| y.frame(f)[o]))
        .collect();
    let ys = Trajectory::new(2, data).unwrap();
    let dens = sub.emission_log_densities(&ys).unwrap();
    let chi = truth.emission().sample_locations().to_vec();
    let (d, s) = (4, chi.len());
    for k in 0..truth.n_states() {
        let st = &truth.emission().states()[k];
        let kyy = kyy_grid(&st.params, &st.noise, &chi).unwrap();
        // the block of the kept outputs, time-major in the kept order
        let idx: Vec<usize> = (0..s)
            .flat_map(|i| keep.iter().map(move |&o| i * d + o))
            .collect();
        let block = Mat::<f64>::from_fn(idx.len(), idx.len(), |a, b| kyy[(idx[a], idx[b])]);
        let lead = Mat::<f64>::from_fn(2, 2, |a, b| block[(a, b)]);
        let (cb, cl) = (
            Cholesky::new(block.as_ref()).unwrap(),
            Cholesky::new(lead.as_ref()).unwrap(),
        );
        for n in 0..3 {
            let f0 = n * (s - 1);
            let r: Vec<f64> = (0..s)
                .flat_map(|i| {
                    keep.iter()
                        .map(move |&o| y.frame(f0 + i)[o] - y.frame(f0)[o])
                })
                .collect();
            let by_hand = cb.log_density(&r).unwrap() - cl.log_density(&[0.0, 0.0]).unwrap();
            close(dens.row(n)[k], by_hand, 1e-10, "marginal density");
        }
    }
}

#[test]
fn predictions_of_a_missing_output_are_calibrated_on_data_from_the_model() {
    let truth = generating_model();
    let (mut inside, mut total) = (0usize, 0usize);
    let mut hits = 0usize;
    let mut segments = 0usize;
    // many short trajectories: errors along one trajectory are correlated (a random walk)
    for seed in 0..40 {
        let (y, z) = truth.sample(8, 100 + seed).unwrap();
        let p = truth.predict_outputs(&y, &[3]).unwrap();
        hits += z
            .iter()
            .zip(&p.segment_states)
            .filter(|(a, b)| a == b)
            .count();
        segments += z.len();
        for f in 1..p.n_frames() {
            let (m, sd) = (p.mean_at(f, 3), p.sd_at(f, 3));
            assert!(sd > 0.0 && sd.is_finite());
            inside += usize::from((y.frame(f)[3] - m).abs() <= 2.0 * sd);
            total += 1;
        }
    }
    let share = inside as f64 / total as f64;
    assert!((0.90..=0.99).contains(&share), "±2 sd covers {share}");
    assert!(
        hits as f64 / segments as f64 > 0.9,
        "path on three outputs: {hits} of {segments}"
    );
}

#[test]
fn bad_output_lists_are_refused_with_their_names() {
    let truth = generating_model();
    let (y, _) = truth.sample(2, 1).unwrap();
    for (missing, expected) in [
        (vec![0, 1, 2, 3], "at least one observed output"),
        (vec![4], "below 4"),
        (vec![1, 1], "each output once"),
    ] {
        let e = truth.predict_outputs(&y, &missing).unwrap_err();
        assert!(matches!(e, LfmError::InvalidOption(_)), "{e}");
        assert!(e.to_string().contains(expected), "{e}");
        assert!(e.to_string().contains("missing"), "{e}");
    }
    assert!(truth.restrict_outputs(&[]).is_err());
    let narrow = Trajectory::new(3, vec![0.0; 3 * 40]).unwrap();
    assert!(truth.predict_outputs(&narrow, &[]).is_err());
}

#[test]
fn the_conditional_covariance_is_the_one_the_density_uses_in_user_units() {
    let truth = generating_model();
    // the same model in other units: values ×3
    let mut json: serde_json::Value = serde_json::from_str(&truth.to_json()).unwrap();
    json["input_scale"] = serde_json::json!(3.0);
    let model = HmmLfm::from_json(&json.to_string()).unwrap();
    let (y, _) = model.sample(3, 8).unwrap();
    let dens = model.emission_log_densities(&y).unwrap();
    let (d, s) = (4, model.emission().segment_len());
    for k in 0..model.n_states() {
        let full = model.segment_covariance(k, false).unwrap();
        let cond = model.segment_covariance(k, true).unwrap();
        assert_eq!((full.dim(), cond.dim()), (s * d, (s - 1) * d));
        assert_eq!(
            (cond.times[0], cond.outputs[0], cond.outputs[5]),
            (full.times[d], 0, 1)
        );
        let st = &model.emission().states()[k];
        let kyy = kyy_grid(&st.params, &st.noise, model.emission().sample_locations()).unwrap();
        let n = s * d;
        for i in 0..n {
            for j in 0..n {
                close(full.at(i, j), 9.0 * kyy[(i, j)], 1e-14, "c² K_yy");
            }
        }
        // the Schur complement by hand
        let k00 = Mat::<f64>::from_fn(d, d, |a, b| full.at(a, b));
        let c00 = Cholesky::new(k00.as_ref()).unwrap();
        let k0r = Mat::<f64>::from_fn(d, n - d, |a, b| full.at(a, d + b));
        let w = c00.solve(k0r.as_ref());
        let m = n - d;
        let mut cm = Mat::<f64>::zeros(m, m);
        for a in 0..m {
            for b in 0..m {
                let schur =
                    full.at(d + a, d + b) - (0..d).map(|i| k0r[(i, a)] * w[(i, b)]).sum::<f64>();
                close(cond.at(a, b), schur, 1e-10, "Schur complement");
                assert_eq!(cond.at(a, b), cond.at(b, a));
                cm[(a, b)] = cond.at(a, b);
                if a == b {
                    assert!(cond.at(a, a) <= full.at(d + a, d + a));
                }
            }
        }
        // the density of every segment is the normal density of its residual after the first
        // sample under the exported matrix, in the data's units
        let chol = Cholesky::new(cm.as_ref()).unwrap();
        for seg in 0..3 {
            let f0 = seg * (s - 1);
            let r: Vec<f64> = (1..s)
                .flat_map(|i| (0..d).map(move |o| (i, o)))
                .map(|(i, o)| y.frame(f0 + i)[o] - y.frame(f0)[o])
                .collect();
            close(
                dens.row(seg)[k],
                chol.log_density(&r).unwrap(),
                1e-9,
                "segment density",
            );
        }
        let corr = cond.to_correlation();
        for a in 0..m {
            close(corr.at(a, a), 1.0, 1e-14, "unit diagonal");
        }
    }
    let e = model.segment_covariance(3, true).unwrap_err();
    assert!(e.to_string().contains("below 3"), "{e}");
}
