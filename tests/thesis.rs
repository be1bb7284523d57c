//! The thesis' walking experiment (CMU subject 07) end to end, from the raw AMC files:
//! reading reproduces the thesis' segments exactly; the binary segments and scores raw AMC
//! like the library does the thesis' own data; a model fitted by `hmmlfm fit` on the seven
//! training trials scores the two held-out trials at least as well as the thesis' trained
//! model, in both first-point modes; and its Viterbi path follows the gait.
//!
//! Needs `../shared` (skips with a `SKIPPED:` message without it, fails with
//! `HMMLFM_REQUIRE_SHARED=1`).

#![allow(clippy::print_stderr)]

mod common;

use std::path::{Path, PathBuf};

use common::thesis::{segments_csv, segments_of, walking_model};
use common::*;
use lfm_kernel::io::{ReadOptions, SkipFrames, read_inputs};
use lfm_kernel::{FirstPoint, HmmLfm, Trajectory};

const JOINTS: &str = "ltibia.rx,rtibia.rx,lradius.rx,rradius.rx";
const SCALE: f64 = 102.121;
/// (trial, leading frames dropped, file of the thesis' segments).
const TRIALS: [(&str, usize, &str); 9] = [
    ("07_01", 2, "train0_07_01.csv"),
    ("07_02", 17, "train1_07_02.csv"),
    ("07_03", 0, "train2_07_03.csv"),
    ("07_06", 106, "train3_07_06.csv"),
    ("07_07", 9, "train4_07_07.csv"),
    ("07_08", 113, "train5_07_08.csv"),
    ("07_09", 80, "train6_07_09.csv"),
    ("07_10", 83, "test0_07_10.csv"),
    ("07_11", 100, "test1_07_11.csv"),
];

fn amc(shared: &Path, trial: &str) -> PathBuf {
    shared.join(format!("data/cmu/07/{trial}.amc"))
}

fn skip_list(trials: &[(&str, usize, &str)]) -> String {
    trials
        .iter()
        .map(|t| t.1.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// A thesis CSV as a trajectory in user units (degrees).
fn csv_trajectory(path: &Path) -> Trajectory {
    let rows = segments_csv(path);
    let mut data = Vec::new();
    for (n, v) in rows.iter().enumerate() {
        data.extend_from_slice(if n == 0 { &v[..] } else { &v[4..] });
    }
    Trajectory::new(4, data.iter().map(|x| x * SCALE).collect()).expect("trajectory")
}

#[test]
fn reading_the_raw_amc_reproduces_the_thesis_segments() {
    let Some(shared) = shared_dir() else { return };
    let paths: Vec<PathBuf> = TRIALS.iter().map(|t| amc(&shared, t.0)).collect();
    let opts = ReadOptions {
        selection: Some(JOINTS.split(',').map(String::from).collect()),
        skip_frames: skip_list(&TRIALS).parse::<SkipFrames>().expect("skip list"),
        ..ReadOptions::default()
    };
    let inputs = read_inputs(&paths, &opts).expect("read the AMC files");
    assert_eq!(inputs.outputs, JOINTS.split(',').collect::<Vec<_>>());
    assert!(inputs.warnings.is_empty(), "{:?}", inputs.warnings);
    let dir = shared.join("data/cmu/derived/thesis_07_segments_csv");
    let mut worst: f64 = 0.0;
    for (seq, (trial, _, file)) in inputs.sequences.iter().zip(TRIALS) {
        // --scale 102.121: model units are the raw degrees divided by the constant
        let ours = segments_of(&seq.trajectory.scaled(1.0 / SCALE), 20);
        let theirs = segments_csv(&dir.join(file));
        assert_eq!(ours.len(), theirs.len(), "{trial}: number of segments");
        for (a, b) in ours.iter().zip(&theirs) {
            for (x, y) in a.iter().zip(b) {
                worst = worst.max((x - y).abs());
            }
        }
    }
    eprintln!("largest difference to the thesis' segments: {worst:e}");
    assert!(worst <= 1e-12, "{worst}");
}

fn write_thesis_model(dir: &Path, fp: FirstPoint) -> PathBuf {
    let shared = shared_dir().expect("shared");
    write(dir, "thesis.json", walking_model(&shared, fp).to_json())
}

#[test]
fn the_binary_segments_and_scores_raw_amc_like_the_library_does_the_thesis_data() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().expect("tempdir");
    let model_path = write_thesis_model(tmp.path(), FirstPoint::Condition);
    let model = walking_model(&shared, FirstPoint::Condition);
    let test = &TRIALS[7..];
    let files: Vec<PathBuf> = test.iter().map(|t| amc(&shared, t.0)).collect();
    let mut args: Vec<std::ffi::OsString> = vec!["segment".into(), model_path.clone().into()];
    args.extend(files.iter().map(|f| f.clone().into()));
    args.extend(["--skip-frames".into(), skip_list(test).into()]);
    let seg: serde_json::Value = serde_json::from_str(&run_ok(
        args.iter().chain([&"--format".into(), &"json".into()]),
    ))
    .expect("segmentation JSON");
    args[0] = "score".into();
    let score: serde_json::Value = serde_json::from_str(&run_ok(
        args.iter().chain([&"--format".into(), &"json".into()]),
    ))
    .expect("scores JSON");
    let dir = shared.join("data/cmu/derived/thesis_07_segments_csv");
    let mut total = 0.0;
    for (i, (trial, _, file)) in test.iter().enumerate() {
        let t = csv_trajectory(&dir.join(file));
        let path = model.segment(&t).expect("viterbi");
        let got: Vec<usize> = seg["sequences"][i]["states"]
            .as_array()
            .expect("states")
            .iter()
            .map(|v| v.as_u64().expect("state") as usize)
            .collect();
        assert_eq!(got, path.states, "{trial}");
        let ll = model.score(&t).expect("score");
        let ours = score["sequences"][i]["log_likelihood"]
            .as_f64()
            .expect("ll");
        assert!(
            (ours - ll).abs() <= 1e-9 * ll.abs(),
            "{trial}: {ours} vs {ll}"
        );
        total += ll;
        eprintln!("{trial}: thesis model, condition mode: log-likelihood {ll:.4}, Viterbi {got:?}");
    }
    let t = score["total"]["log_likelihood"].as_f64().expect("total");
    assert!((t - total).abs() <= 1e-9 * total.abs());
}

/// Fits on the seven training trials with the binary (`--forces 3 --scale 102.121`, default
/// settings otherwise), returns the model file.
fn fit_training(shared: &Path, dir: &Path, fp: &str) -> PathBuf {
    let out = dir.join(format!("ours_{fp}.json"));
    let train = &TRIALS[..7];
    let mut args: Vec<std::ffi::OsString> = vec!["fit".into()];
    args.extend(train.iter().map(|t| amc(shared, t.0).into()));
    for a in [
        "--joints",
        JOINTS,
        "--skip-frames",
        &skip_list(train),
        "--forces",
        "3",
        "--scale",
        "102.121",
        "--first-point",
        fp,
        "-o",
    ] {
        args.push(a.into());
    }
    args.push(out.clone().into());
    let t0 = std::time::Instant::now();
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    eprintln!(
        "fit ({fp}) in {:.1} s:\n{}",
        t0.elapsed().as_secs_f64(),
        stderr(&o)
    );
    out
}

/// Held-out total log-likelihood of 07_10 and 07_11 (`score --format json`).
fn held_out(shared: &Path, model: &Path, fp: &str) -> f64 {
    let test = &TRIALS[7..];
    let mut args: Vec<std::ffi::OsString> = vec!["score".into(), model.into()];
    args.extend(test.iter().map(|t| amc(shared, t.0).into()));
    for a in [
        "--skip-frames",
        &skip_list(test),
        "--first-point",
        fp,
        "--format",
        "json",
    ] {
        args.push(a.into());
    }
    let v: serde_json::Value = serde_json::from_str(&run_ok(&args)).expect("scores JSON");
    v["total"]["log_likelihood"].as_f64().expect("total")
}

/// The lag `L` in 2…10 that maximises the fraction of `n` with `z[n] = z[n+L]`, pooled over
/// sequences, and the fractions.
fn gait_lag(paths: &[Vec<usize>]) -> (usize, Vec<f64>) {
    let fractions: Vec<f64> = (2..=10)
        .map(|l| {
            let (same, pairs) = paths.iter().fold((0usize, 0usize), |(s, p), z| {
                let n = z.len().saturating_sub(l);
                (s + (0..n).filter(|&i| z[i] == z[i + l]).count(), p + n)
            });
            same as f64 / pairs as f64
        })
        .collect();
    let best = (0..fractions.len()).fold(0, |b, i| if fractions[i] > fractions[b] { i } else { b });
    (best + 2, fractions)
}

fn fit_and_compare(fp: &str) {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().expect("tempdir");
    let ours = fit_training(&shared, tmp.path(), fp);
    let mode: FirstPoint = fp.parse().expect("mode");
    let thesis = write_thesis_model(tmp.path(), mode);
    let (l_ours, l_thesis) = (held_out(&shared, &ours, fp), held_out(&shared, &thesis, fp));
    eprintln!(
        "{fp} mode, held-out log-likelihood of 07_10 + 07_11: ours {l_ours:.4}, thesis \
         {l_thesis:.4}"
    );
    assert!(
        l_ours >= l_thesis,
        "{fp}: ours {l_ours} < thesis {l_thesis}"
    );

    // the Viterbi path of all nine trials follows the gait
    let mut args: Vec<std::ffi::OsString> = vec!["segment".into(), ours.clone().into()];
    args.extend(TRIALS.iter().map(|t| amc(&shared, t.0).into()));
    args.extend(["--skip-frames".into(), skip_list(&TRIALS).into()]);
    let paths: Vec<Vec<usize>> = states_by_sequence(&run_ok(&args))
        .into_iter()
        .map(|(_, z)| z)
        .collect();
    let (lag, fractions) = gait_lag(&paths);
    eprintln!("{fp} mode: gait lag {lag}; fraction z[n] = z[n+L] for L = 2…10: {fractions:.3?}");
    for (i, z) in paths.iter().enumerate() {
        eprintln!("  {}: {z:?}", TRIALS[i].0);
    }
    let model = HmmLfm::from_json(&std::fs::read_to_string(&ours).expect("model")).expect("json");
    assert_eq!(model.emission().first_point(), mode);
    assert_eq!(model.input_scale(), SCALE);
    assert!((6..=8).contains(&lag), "gait lag {lag}: {fractions:?}");
}

#[test]
fn a_fit_on_the_training_trials_beats_the_thesis_model_held_out_in_condition_mode() {
    fit_and_compare("condition");
}

#[test]
fn a_fit_on_the_training_trials_beats_the_thesis_model_held_out_in_joint_mode() {
    fit_and_compare("joint");
}

#[test]
fn real_file_quirks_through_the_binary() {
    let Some(shared) = shared_dir() else { return };
    let tmp = tempfile::tempdir().expect("tempdir");
    let model = write_thesis_model(tmp.path(), FirstPoint::Condition);
    let cmu = shared.join("data/cmu");
    let score = |extra: &[&Path]| {
        let mut a: Vec<std::ffi::OsString> = vec!["score".into(), model.clone().into()];
        a.extend(extra.iter().map(|p| p.as_os_str().to_os_string()));
        run(&a)
    };
    // the last frame of 07_12 lacks `ltoes`: a warning, and 244 frames are used
    let o = score(&[&cmu.join("07/07_12.amc")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("warning:") && e.contains("the last frame (245) is incomplete"),
        "{e}"
    );
    assert!(e.contains("244 frames -> 12 segments"), "{e}");
    // CRLF (35_01, with 35.asf found beside it), and frame numbers from 10 (trimmed 07_03,
    // whose skeleton is given explicitly)
    let o = score(&[&cmu.join("35/35_01.amc")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let trimmed = run_ok([
        "score".as_ref(),
        model.as_os_str(),
        cmu.join("07/trimmed/07_03.amc").as_os_str(),
        "--asf".as_ref(),
        cmu.join("07/07.asf").as_os_str(),
    ]);
    let full = run_ok([
        "score".as_ref(),
        model.as_os_str(),
        cmu.join("07/07_03.amc").as_os_str(),
        "--skip-frames".as_ref(),
        "9".as_ref(),
    ]);
    let ll = |csv: &str| read_csv(csv).1[0][2].clone();
    assert_eq!(ll(&trimmed), ll(&full));
}
