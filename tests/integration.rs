//! End-to-end tests that run the real `hmmlfm` binary: help, the bundled example, the
//! sample → fit → segment round trip, output formats, thread independence, data safety and
//! bad input (exit code 2, one clear line naming the file and line or field, no partial
//! output).

#![allow(clippy::print_stderr)]

mod common;

use std::path::{Path, PathBuf};

use common::thesis::{best_permutation_accuracy, generating_model};
use common::*;
use lfm_kernel::HmmLfm;

fn example(name: &str) -> PathBuf {
    repo_root().join("examples").join(name)
}

#[test]
fn version_flag_prints_the_package_version() {
    let out = hmmlfm().arg("--version").output().expect("run hmmlfm");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf-8");
    assert_eq!(text.trim(), format!("hmmlfm {}", env!("CARGO_PKG_VERSION")));
}

#[test]
fn unknown_usage_exits_with_code_two() {
    let out = hmmlfm().arg("frobnicate").output().expect("run hmmlfm");
    assert_eq!(out.status.code(), Some(2));
    let out = run(["fit", "x.csv", "--states", "zero"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(["fit", "x.csv", "--scale=-3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("expected max-abs, none or a positive number"));
}

#[test]
fn help_explains_every_flag_with_examples() {
    let top = run_ok(["--help"]);
    for word in [
        "fit",
        "segment",
        "sample",
        "score",
        "Examples:",
        "Exit codes",
    ] {
        assert!(top.contains(word), "--help lacks {word}:\n{top}");
    }
    let flags: [(&str, &[&str]); 4] = [
        (
            "fit",
            &[
                "--output",
                "--states",
                "--forces",
                "--segment-len",
                "--times",
                "--scale",
                "--first-point",
                "--max-iter",
                "--tol",
                "--n-init",
                "--seed",
                "--init",
                "--pseudo-count",
                "--threads",
                "--columns",
                "--joints",
                "--asf",
                "--skip-frames",
                "--resample",
                "--amc-rate",
            ],
        ),
        (
            "segment",
            &[
                "--output",
                "--posteriors",
                "--format",
                "--first-point",
                "--threads",
                "--columns",
                "--joints",
                "--asf",
                "--skip-frames",
                "--resample",
            ],
        ),
        (
            "sample",
            &["--segments", "--sequences", "--seed", "--output"],
        ),
        (
            "score",
            &[
                "--output",
                "--format",
                "--first-point",
                "--per",
                "--threads",
                "--columns",
                "--joints",
                "--asf",
                "--skip-frames",
                "--resample",
            ],
        ),
    ];
    for (sub, fl) in flags {
        let help = run_ok([sub, "--help"]);
        assert!(help.contains("Examples:"), "{sub} --help has no examples");
        assert!(
            help.contains(&format!("hmmlfm {sub} ")),
            "{sub}: no example command"
        );
        for f in fl {
            assert!(help.contains(f), "{sub} --help lacks {f}");
        }
        assert!(help.contains("e.g."), "{sub} --help has no flag examples");
    }
}

#[test]
fn the_bundled_example_is_the_thesis_model_and_its_sample() {
    let text = std::fs::read_to_string(example("thesis_synthetic_model.json")).expect("read");
    let model = HmmLfm::from_json(&text).expect("valid model");
    assert_eq!(model.to_json(), generating_model().to_json());
    // examples/synthetic.csv is exactly what its documented command writes
    let model_path = example("thesis_synthetic_model.json");
    let m = model_path.to_str().expect("utf-8 path");
    let csv = run_ok([
        "sample",
        m,
        "--segments",
        "20",
        "--sequences",
        "6",
        "--seed",
        "1",
    ]);
    let committed = std::fs::read_to_string(example("synthetic.csv")).expect("read");
    assert!(
        csv == committed,
        "examples/synthetic.csv is not what `hmmlfm sample examples/thesis_synthetic_model.json \
         --segments 20 --sequences 6 --seed 1` writes: regenerate it"
    );
}

/// States per segment from a samples CSV (`state` of frame `n(S−1)+1`, inside segment n).
fn true_states(csv: &str, s: usize) -> Vec<Vec<usize>> {
    let (header, rows) = read_csv(csv);
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    let (cs, cf, cz) = (col("sequence"), col("frame"), col("state"));
    let mut out: Vec<(String, Vec<usize>)> = Vec::new();
    for r in &rows {
        let f: usize = r[cf].parse().expect("frame");
        if out.last().is_none_or(|(name, _)| *name != r[cs]) {
            out.push((r[cs].clone(), Vec::new()));
        }
        if f % (s - 1) == 1 {
            out.last_mut()
                .expect("sequence")
                .1
                .push(r[cz].parse().expect("state"));
        }
    }
    out.into_iter().map(|(_, z)| z).collect()
}

#[test]
fn the_readme_command_fits_and_segments_the_bundled_example() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let model = tmp.path().join("model.json");
    let data = example("synthetic.csv");
    let o = hmmlfm()
        .args([
            "fit".as_ref(),
            data.as_os_str(),
            "-o".as_ref(),
            model.as_os_str(),
        ])
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(o.stdout.is_empty(), "fit -o printed results to stdout");
    let err = stderr(&o);
    for word in ["states used", "log-likelihood", "AIC", "BIC", "time"] {
        assert!(err.contains(word), "summary lacks {word}:\n{err}");
    }
    // one line per restart
    for r in 1..=4 {
        assert!(
            err.contains(&format!("restart {r}: objective ")),
            "no line for restart {r}:\n{err}"
        );
    }
    let seg = run_ok([model.as_os_str(), data.as_os_str()].iter().fold(
        vec![std::ffi::OsString::from("segment")],
        |mut v, a| {
            v.push(a.into());
            v
        },
    ));
    let decoded: Vec<Vec<usize>> = states_by_sequence(&seg)
        .into_iter()
        .map(|(_, z)| z)
        .collect();
    let truth = true_states(&std::fs::read_to_string(&data).expect("read"), 20);
    let acc = best_permutation_accuracy(&decoded, &truth, 3);
    eprintln!(
        "bundled example: accuracy {:.1} % on its 120 training segments",
        100.0 * acc
    );
    assert!(acc >= 0.95, "{acc}");
}

#[test]
fn repairs_are_reported_and_their_flags_checked() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let model = tmp.path().join("model.json");
    let data = example("synthetic.csv");
    // With a share of 0.9999 a state needs 39.996 of the 120 segments' expected 40 to count
    // as used: all three would have to hold within 0.01 of 40 expected segments at once (the
    // example's true states hold 79, 18 and 23), which a fit's continuous responsibilities do
    // not hit. So the budget is spent whatever the rounding of the fit's path (at 0.99 a
    // repaired fit could end at 39.8 and stop after one repair), and a budget of none turns
    // repairs off.
    let fit = |budget: &str| {
        hmmlfm()
            .args([
                "fit".as_ref(),
                data.as_os_str(),
                "-o".as_ref(),
                model.as_os_str(),
            ])
            .args([
                "--n-init",
                "1",
                "--repair-share",
                "0.9999",
                "--max-repairs",
                budget,
            ])
            .output()
            .expect("run")
    };
    for (budget, repairs) in [("2", 2), ("0", 0)] {
        let o = fit(budget);
        assert!(o.status.success(), "{}", stderr(&o));
        let err = stderr(&o);
        let lines = err
            .lines()
            .filter(|l| l.contains("repair before M-step"))
            .count();
        assert_eq!(lines, repairs, "{err}");
        if repairs > 0 {
            assert!(err.contains(&format!(", {repairs} repairs,")), "{err}");
        }
    }
    HmmLfm::from_json(&std::fs::read_to_string(&model).expect("read")).expect("json");
    for bad in ["1", "-0.5", "x"] {
        let o = hmmlfm()
            .args([
                "fit".as_ref(),
                data.as_os_str(),
                "--repair-share".as_ref(),
                bad.as_ref(),
            ])
            .output()
            .expect("run");
        assert_eq!(o.status.code(), Some(2), "{bad}");
        assert!(stderr(&o).contains("[0, 1)"), "{bad}: {}", stderr(&o));
    }
}

#[test]
fn fix_tie_and_prior_flags_reach_the_model_and_bad_ones_exit_two() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let model = tmp.path().join("model.json");
    let data = example("synthetic.csv");
    let o = hmmlfm()
        .args([
            "fit".as_ref(),
            data.as_os_str(),
            "-o".as_ref(),
            model.as_os_str(),
        ])
        .args([
            "--n-init",
            "1",
            "--max-iter",
            "3",
            "--scale",
            "none",
            "--fix",
            "sensitivity=1",
            "--fix",
            "states[2].damper[0]=4",
            "--tie",
            "noise_var",
        ])
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", stderr(&o));
    // 59 free parameters, minus 12 sensitivities, one damper and 3 tied noise variances
    // per state, plus 8 per state for the learned start
    assert!(stderr(&o).contains("(61 free parameters"), "{}", stderr(&o));
    let json = std::fs::read_to_string(&model).expect("read");
    let m = HmmLfm::from_json(&json).expect("json");
    for s in m.emission().states() {
        assert!(s.params.sensitivity_flat().iter().all(|&v| v == 1.0));
        assert!(
            s.noise
                .as_slice()
                .iter()
                .all(|&v| v == s.noise.as_slice()[0])
        );
    }
    assert_eq!(m.emission().states()[2].params.damper()[0], 4.0);
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    assert_eq!(
        v["constraints"]["tied"][0][0].as_str(),
        Some("states[*].noise_var[*]")
    );
    assert!(v["priors"]["parameters"].is_array());
    // maximum likelihood writes no priors
    let o = hmmlfm()
        .args([
            "fit".as_ref(),
            data.as_os_str(),
            "-o".as_ref(),
            model.as_os_str(),
        ])
        .args([
            "--n-init",
            "1",
            "--max-iter",
            "2",
            "--prior",
            "none",
            "--start",
            "none",
        ])
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", stderr(&o));
    let json = std::fs::read_to_string(&model).expect("read");
    assert!(
        !json.contains("priors") && !json.contains("\"start\""),
        "{json}"
    );
    for (flag, value, expected) in [
        ("--fix", "spring=-1", "a spring must be positive"),
        ("--fix", "springs=1", "unknown parameter \"springs\""),
        ("--fix", "sensitivity", "expected PARAM=VALUE"),
        ("--fix", "spring[9]=1", "output index 9 is out of range"),
        ("--tie", "lengthscale", "nothing to tie"),
        ("--prior", "flat", "expected default"),
        ("--start", "zero", "expected learned or none"),
    ] {
        let o = hmmlfm()
            .args([
                "fit".as_ref(),
                data.as_os_str(),
                flag.as_ref(),
                value.as_ref(),
            ])
            .output()
            .expect("run");
        assert_eq!(o.status.code(), Some(2), "{flag} {value}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(expected),
            "{flag} {value}: {}",
            stderr(&o)
        );
        let err = stderr(&o);
        let errors: Vec<&str> = err.lines().filter(|l| l.contains("error")).collect();
        assert_eq!(errors.len(), 1, "{}", stderr(&o));
    }
}

#[test]
fn sample_fit_segment_round_trip_recovers_the_states() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let m = example("thesis_synthetic_model.json");
    let (train, test, model) = (
        tmp.path().join("train.csv"),
        tmp.path().join("test.csv"),
        tmp.path().join("fitted.json"),
    );
    for (path, seed) in [(&train, "11"), (&test, "12")] {
        let mut a: Vec<std::ffi::OsString> = vec!["sample".into(), m.clone().into()];
        for x in [
            "--segments",
            "20",
            "--sequences",
            "10",
            "--seed",
            seed,
            "-o",
        ] {
            a.push(x.into());
        }
        a.push(path.into());
        run_ok(&a);
    }
    // fit reads what sample writes without any flag
    let t0 = std::time::Instant::now();
    run_ok([
        "fit".as_ref(),
        train.as_os_str(),
        "-o".as_ref(),
        model.as_os_str(),
    ]);
    let fit_time = t0.elapsed().as_secs_f64();
    let fitted = HmmLfm::from_json(&std::fs::read_to_string(&model).expect("read")).expect("json");
    assert_eq!(fitted.outputs(), ["y0", "y1", "y2", "y3"]);
    let seg = run_ok(["segment".as_ref(), model.as_os_str(), test.as_os_str()]);
    let decoded: Vec<Vec<usize>> = states_by_sequence(&seg)
        .into_iter()
        .map(|(_, z)| z)
        .collect();
    let truth = true_states(&std::fs::read_to_string(&test).expect("read"), 20);
    assert_eq!(decoded.len(), 10);
    let acc = best_permutation_accuracy(&decoded, &truth, 3);
    eprintln!(
        "round trip: held-out accuracy {:.2} % on 200 segments (fit {fit_time:.1} s)",
        100.0 * acc
    );
    assert!(acc >= 0.98, "held-out accuracy {acc}");
}

#[test]
fn a_fit_with_fixed_sensitivities_recovers_the_thesis_parameters() {
    // Issue 11's synthetic check as the thesis ran it: 20 sequences of 20 segments from the
    // thesis' model, fitted in its units with every sensitivity fixed to 1. Sample seed 1;
    // the maximum-likelihood estimate of a finite sample is not the truth, and at sample
    // seed 0 one spring (an output with damping ratio 4.5) is 26.5 % off whatever the search
    // (BENCHMARKS.md, *The guarded smooth box lands*).
    let tmp = tempfile::tempdir().expect("tempdir");
    let m = example("thesis_synthetic_model.json");
    let (data, model) = (tmp.path().join("syn.csv"), tmp.path().join("fitted.json"));
    let mut a: Vec<std::ffi::OsString> = vec!["sample".into(), m.clone().into()];
    for x in ["--segments", "20", "--sequences", "20", "--seed", "1", "-o"] {
        a.push(x.into());
    }
    a.push(data.clone().into());
    run_ok(&a);
    run_ok([
        "fit".as_ref(),
        data.as_os_str(),
        "--scale".as_ref(),
        "none".as_ref(),
        "--fix".as_ref(),
        "sensitivity=1".as_ref(),
        "-o".as_ref(),
        model.as_os_str(),
    ]);
    let read =
        |p: &Path| HmmLfm::from_json(&std::fs::read_to_string(p).expect("read")).expect("json");
    let (truth, fitted) = (read(&m), read(&model));
    let (ts, fs) = (truth.emission().states(), fitted.emission().states());
    let rel = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| ((x - y) / y).abs())
            .fold(0.0f64, f64::max)
    };
    let mut best = (f64::INFINITY, [0usize; 3]);
    for perm in [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ] {
        let worst = (0..3)
            .map(|k| {
                let (f, t) = (&fs[perm[k]].params, &ts[k].params);
                rel(f.spring(), t.spring()).max(rel(f.damper(), t.damper()))
            })
            .fold(0.0f64, f64::max);
        if worst < best.0 {
            best = (worst, perm);
        }
    }
    let (worst, perm) = best;
    eprintln!(
        "fixed sensitivities: largest spring or damper error {:.1} %",
        100.0 * worst
    );
    assert!(
        worst <= 0.2,
        "a spring or damper {:.1} % off",
        100.0 * worst
    );
    for k in 0..3 {
        let (f, t) = (&fs[perm[k]].params, &ts[k].params);
        for (a, b) in f.lengthscale().iter().zip(t.lengthscale()) {
            assert!((a / b).ln().abs() <= 2f64.ln(), "lengthscale {a} vs {b}");
        }
        assert!(f.sensitivity_flat().iter().all(|&s| s == 1.0));
    }
}

#[test]
fn samples_follow_the_library_and_are_in_user_units() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(example("thesis_synthetic_model.json")).expect("read"),
    )
    .expect("json");
    v["input_scale"] = serde_json::json!(2.5);
    let scaled = write(tmp.path(), "scaled.json", v.to_string());
    let csv = run_ok([
        "sample".as_ref(),
        scaled.as_os_str(),
        "--segments".as_ref(),
        "3".as_ref(),
        "--sequences".as_ref(),
        "2".as_ref(),
        "--seed".as_ref(),
        "5".as_ref(),
    ]);
    let (header, rows) = read_csv(&csv);
    assert_eq!(
        header,
        ["sequence", "frame", "state", "y0", "y1", "y2", "y3"]
    );
    assert_eq!(rows.len(), 2 * (3 * 19 + 1));
    let truth = generating_model();
    for seq in 0..2 {
        let (y, z) = truth.sample(3, 5 * 1_000_003 + seq as u64).expect("sample");
        for f in 0..y.n_frames() {
            let r = &rows[seq * y.n_frames() + f];
            assert_eq!(r[0], seq.to_string());
            assert_eq!(r[1], f.to_string());
            // a frame shared by two segments carries the later segment's state
            assert_eq!(r[2], z[(f / 19).min(2)].to_string(), "frame {f}");
            for d in 0..4 {
                let x: f64 = r[3 + d].parse().expect("number");
                assert!((x - 2.5 * y.frame(f)[d]).abs() <= 1e-12 * (1.0 + x.abs()));
            }
        }
    }
}

#[test]
fn segment_and_score_formats() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let m = example("thesis_synthetic_model.json");
    let data = example("synthetic.csv");
    let base = |sub: &str| -> Vec<std::ffi::OsString> {
        vec![sub.into(), m.clone().into(), data.clone().into()]
    };
    // CSV with posteriors
    let mut a = base("segment");
    a.push("--posteriors".into());
    let csv = run_ok(&a);
    let (header, rows) = read_csv(&csv);
    assert_eq!(
        header,
        [
            "sequence",
            "segment",
            "start_frame",
            "end_frame",
            "state",
            "p_0",
            "p_1",
            "p_2"
        ]
    );
    assert_eq!(rows.len(), 120);
    assert_eq!(rows[0][0], format!("{}#0", data.display()));
    for r in &rows {
        let n: usize = r[1].parse().expect("segment");
        assert_eq!(r[2], (19 * n).to_string());
        assert_eq!(r[3], (19 * n + 19).to_string());
        let p: f64 = r[5..].iter().map(|x| x.parse::<f64>().expect("p")).sum();
        assert!((p - 1.0).abs() < 1e-9);
    }
    // JSON, chosen by the -o extension, with the same states
    let out = tmp.path().join("seg.json");
    let mut a = base("segment");
    a.extend(["--posteriors".into(), "-o".into(), out.clone().into()]);
    assert!(run_ok(&a).is_empty(), "results went to stdout despite -o");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
    let seqs = v["sequences"].as_array().expect("sequences");
    assert_eq!(seqs.len(), 6);
    let by_csv = states_by_sequence(&csv);
    for (s, (name, z)) in seqs.iter().zip(&by_csv) {
        assert_eq!(s["sequence"].as_str(), Some(name.as_str()));
        let states: Vec<usize> = s["states"]
            .as_array()
            .expect("states")
            .iter()
            .map(|x| x.as_u64().expect("state") as usize)
            .collect();
        assert_eq!(&states, z);
        assert!(s["log_probability"].as_f64().expect("lp").is_finite());
        assert_eq!(s["start_frames"][1].as_u64(), Some(19));
        assert_eq!(s["posteriors"].as_array().expect("posteriors").len(), 20);
    }
    // scores: CSV and JSON agree with the library
    let csv = run_ok(base("score"));
    let (header, rows) = read_csv(&csv);
    assert_eq!(
        header,
        [
            "sequence",
            "segments",
            "frames",
            "values",
            "log_likelihood",
            "per_frame"
        ]
    );
    let mut a = base("score");
    a.extend(["--format".into(), "json".into()]);
    let v: serde_json::Value = serde_json::from_str(&run_ok(&a)).expect("json");
    let inputs = lfm_kernel::io::read_inputs(std::slice::from_ref(&data), &Default::default())
        .expect("read");
    let truth = generating_model();
    let mut total = 0.0;
    for (i, (r, s)) in rows.iter().zip(&inputs.sequences).enumerate() {
        let ll = truth.score(&s.trajectory).expect("score");
        let x: f64 = r[4].parse().expect("ll");
        assert_eq!(r[1], "20");
        // condition mode: 19 frames of 4 outputs per segment
        assert_eq!(r[2], "380");
        assert_eq!(r[3], "1520");
        assert!((x - ll).abs() <= 1e-12 * ll.abs(), "{x} vs {ll}");
        let per_frame: f64 = r[5].parse().expect("per frame");
        assert!((per_frame - x / 380.0).abs() <= 1e-12 * per_frame.abs());
        assert_eq!(v["sequences"][i]["log_likelihood"].as_f64(), Some(x));
        total += x;
    }
    let t = &v["total"];
    assert!((t["log_likelihood"].as_f64().expect("total") - total).abs() <= 1e-9 * total.abs());
    assert_eq!(t["values"].as_u64(), Some(6 * 1520));
    // per segment: the Viterbi states of `segment`, and figures that sum to the sequence's
    let mut a = base("score");
    a.extend(["--per".into(), "segment".into()]);
    let (header, seg_rows) = read_csv(&run_ok(&a));
    assert_eq!(
        header,
        [
            "sequence",
            "segment",
            "start_frame",
            "end_frame",
            "state",
            "log_likelihood"
        ]
    );
    assert_eq!(seg_rows.len(), 6 * 20);
    for (name, z) in &by_csv {
        let mine: Vec<&Vec<String>> = seg_rows.iter().filter(|r| &r[0] == name).collect();
        let states: Vec<usize> = mine.iter().map(|r| r[4].parse().expect("state")).collect();
        assert_eq!(&states, z, "{name}");
        let sum: f64 = mine.iter().map(|r| r[5].parse::<f64>().expect("ll")).sum();
        let whole: f64 = rows.iter().find(|r| &r[0] == name).expect("row")[4]
            .parse()
            .expect("ll");
        assert!(
            (sum - whole).abs() <= 1e-9 * whole.abs(),
            "{name}: {sum} vs {whole}"
        );
        assert_eq!(mine[1][2], "19");
        assert_eq!(mine[1][3], "38");
    }
}

#[test]
fn results_do_not_depend_on_the_number_of_threads() {
    let data = example("synthetic.csv");
    let fit = |threads: &str| {
        run_ok([
            "fit".as_ref(),
            data.as_os_str(),
            "--n-init".as_ref(),
            "2".as_ref(),
            "--max-iter".as_ref(),
            "3".as_ref(),
            "--seed".as_ref(),
            "9".as_ref(),
            "--threads".as_ref(),
            threads.as_ref(),
        ])
    };
    let one = fit("1");
    assert!(one.contains("\"format\": \"hmmlfm-model\""));
    assert_eq!(one, fit("2"));
}

#[test]
fn skip_frames_and_resample() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let m = example("thesis_synthetic_model.json");
    let (y, _) = generating_model().sample(3, 1).expect("sample");
    // irregular times: frame i at 0.1 i + 0.03 sin(i)
    let mut text = String::from("time,y0,y1,y2,y3\n");
    for f in 0..y.n_frames() {
        let t = 0.1 * f as f64 + 0.03 * (f as f64).sin();
        let v = y.frame(f);
        text += &format!("{t},{},{},{},{}\n", v[0], v[1], v[2], v[3]);
    }
    let irregular = write(tmp.path(), "irregular.csv", &text);
    let o = run([m.as_os_str(), irregular.as_os_str()].iter().fold(
        vec![std::ffi::OsString::from("score")],
        |mut v, a| {
            v.push(a.into());
            v
        },
    ));
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("irregular.csv:4: the time column is not uniform"),
        "{e}"
    );
    assert!(e.contains("--resample"), "{e}");
    let mut a: Vec<std::ffi::OsString> =
        vec!["score".into(), m.clone().into(), irregular.clone().into()];
    a.extend([
        "--resample".into(),
        "10".into(),
        "--skip-frames".into(),
        "1".into(),
    ]);
    let o = run(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let (_, rows) = read_csv(&String::from_utf8(o.stdout.clone()).expect("utf-8"));
    // 58 frames, 1 skipped; the other 57 span 5.59 s: 56 frames at 10 Hz, 2 segments (39
    // frames), 17 dropped
    assert_eq!(rows[0][1], "2");
    let e = stderr(&o);
    assert!(
        e.contains("56 frames after skipping 1 and resampling at 10 Hz"),
        "{e}"
    );
    assert!(e.contains("17 trailing frames dropped"), "{e}");
}

/// Runs a command that must fail on bad input: exit code 2, exactly one `error:` line that
/// contains every `expected` piece, no panic, and no `out` file left behind.
fn bad_input(args: &[&std::ffi::OsStr], out: &Path, expected: &[&str]) {
    let o = hmmlfm().args(args).output().expect("run hmmlfm");
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.contains("error:")).collect();
    assert_eq!(errors.len(), 1, "{args:?}: {err}");
    for piece in expected {
        assert!(
            errors[0].contains(piece),
            "{args:?}: {:?} lacks {piece:?}",
            errors[0]
        );
    }
    assert!(!out.exists(), "{args:?} left {} behind", out.display());
    assert!(o.stdout.is_empty(), "{args:?} printed results");
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().expect("dir"))
        .expect("list")
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

const ASF: &str = "# test skeleton\n:version 1.10\n:name VICON\n:units\n  angle deg\n:root\n   order TX TY TZ RX RY RZ  \n:bonedata\n  begin\n     id 1\n     name knee\n     dof rx\n     limits (-10.0 170.0)\n  end\n  begin\n     id 2\n     name hip\n     dof ry rz\n     limits (-20.0 10.0)\n            (0.0 20.0)\n  end\n:hierarchy\n  begin\n    root knee hip\n  end\n";

fn amc_text(frames: usize, edit: impl Fn(usize, &str) -> Option<String>) -> String {
    let mut s = String::from("#!OML:ASF F:\\x.ASF\n:FULLY-SPECIFIED\n:DEGREES\n");
    for f in 1..=frames {
        s += &format!("{f}\n");
        for line in [
            format!("root 1 2 3 4 5 {f}"),
            format!("hip {} 0.5", f as f64 * 0.1),
            format!("knee {}e-001", f),
        ] {
            match edit(f, &line) {
                Some(l) if l.is_empty() => {}
                Some(l) => s += &format!("{l}\n"),
                None => s += &format!("{line}\n"),
            }
        }
    }
    s
}

#[test]
fn bad_input_fails_cleanly_with_one_line_naming_the_place() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    let out = dir.join("out.json");
    let os = |s: &str| std::ffi::OsString::from(s);
    let p = |path: &Path| path.as_os_str().to_os_string();
    let fit = |file: &Path, extra: &[&str]| -> Vec<std::ffi::OsString> {
        let mut v = vec![os("fit"), p(file)];
        v.extend(extra.iter().map(|s| os(s)));
        v.extend([os("-o"), p(&out)]);
        v
    };
    let check = |args: Vec<std::ffi::OsString>, expected: &[&str]| {
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        bad_input(&refs, &out, expected);
    };

    // CSV
    let header = "y0,y1\n";
    let rows: String = (0..40).map(|i| format!("{},{}\n", i, i * 2)).collect();
    let cases: [(&str, String, &[&str]); 7] = [
        (
            "empty.csv",
            String::new(),
            &["empty.csv: empty file", "header row"],
        ),
        ("header.csv", header.into(), &["header.csv: no data rows"]),
        (
            "text.csv",
            format!("{header}1,2\n3,abc\n{rows}"),
            &["text.csv:3:", "column \"y1\"", "\"abc\" is not a number"],
        ),
        (
            "inf.csv",
            format!("{header}1,inf\n{rows}"),
            &["inf.csv:2:", "inf is not a finite"],
        ),
        (
            "neginf.csv",
            format!("{header}{rows}-inf,1\n"),
            &["neginf.csv:42:", "-inf is not a finite"],
        ),
        (
            "ragged.csv",
            format!("{header}1,2\n3\n{rows}"),
            &["ragged.csv:3:", "row has 1 field, the header has 2"],
        ),
        (
            "short.csv",
            format!("{header}{}", &rows[..rows.find("10,").expect("row 10")]),
            &[
                "short.csv:",
                "10 frames, fewer than one segment of 20 frames",
            ],
        ),
    ];
    for (name, text, expected) in cases {
        let f = write(dir, name, text);
        check(fit(&f, &[]), expected);
    }
    let good = write(dir, "good.csv", format!("{header}{rows}"));
    check(
        fit(&good, &["--columns", "y0,y9"]),
        &["good.csv: no column \"y9\""],
    );
    // options out of range are named as the command line spells them, with the range
    check(
        fit(&good, &["--segment-len", "1"]),
        &["--segment-len 1: expected a whole number >= 2"],
    );
    check(fit(&good, &["--times", "2:1"]), &["--times", "FIRST:LAST"]);
    check(
        fit(&good, &["--skip-frames", "1,2"]),
        &["--skip-frames lists 2 numbers for 1 input files"],
    );
    check(
        fit(&good, &["--skip-frames", "40"]),
        &["good.csv: --skip-frames 40 drops all of its 40 frames"],
    );
    check(
        fit(&good, &["--skip-frames", "25"]),
        &["good.csv: 15 frames after skipping 25, fewer than one segment"],
    );
    let flat = write(dir, "flat.csv", format!("{header}{}", "1,1\n".repeat(40)));
    check(fit(&flat, &["--scale", "none"]), &["fit:", "zero variance"]);

    // AMC / ASF
    let asf = write(dir, "skel.asf", ASF);
    let ok_amc = write(dir, "ok.amc", amc_text(40, |_, _| None));
    check(fit(&ok_amc, &[]), &["fitting AMC files needs --joints"]);
    check(
        fit(&ok_amc, &["--joints", "ankle.rx"]),
        &["skel.asf: unknown joint \"ankle.rx\"", "no bone \"ankle\""],
    );
    check(
        fit(&ok_amc, &["--joints", "knee.ry"]),
        &["skel.asf: bone \"knee\" has no DOF \"ry\" (its DOFs: rx)"],
    );
    let missing = write(
        dir,
        "missing.amc",
        amc_text(40, |f, l| {
            (f == 7 && l.starts_with("hip")).then(String::new)
        }),
    );
    check(
        fit(&missing, &["--joints", "knee.rx"]),
        &["missing.amc:", "frame 7 is missing bone(s) hip"],
    );
    let text_value = write(
        dir,
        "text.amc",
        amc_text(40, |f, l| {
            (f == 3 && l.starts_with("knee")).then(|| "knee 1.5x".into())
        }),
    );
    check(
        fit(&text_value, &["--joints", "knee"]),
        &[
            "text.amc:15:",
            "bone \"knee\", DOF rx: \"1.5x\" is not a number",
        ],
    );
    // no skeleton beside the file nor in its parent folder (`dir` has one, a level higher)
    let no_asf_dir = dir.join("noasf").join("deeper");
    std::fs::create_dir_all(&no_asf_dir).expect("mkdir");
    let lonely = write(&no_asf_dir, "lonely.amc", amc_text(40, |_, _| None));
    check(
        fit(&lonely, &["--joints", "knee"]),
        &[
            "lonely.amc: no ASF skeleton",
            "deeper or in its parent",
            "noasf",
            "--asf",
        ],
    );

    // model JSON
    let data = example("synthetic.csv");
    let truth: serde_json::Value = serde_json::from_str(&generating_model().to_json()).expect("j");
    let segment = |model: &Path| vec![os("segment"), p(model), p(&data), os("-o"), p(&out)];
    let mutate = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = truth.clone();
        f(&mut v);
        v.to_string()
    };
    let models: Vec<(&str, String, &[&str])> = vec![
        (
            "notjson.json",
            "{ this is not json".into(),
            &[
                "notjson.json: invalid model: (document): not a valid model JSON",
                "line 1",
            ],
        ),
        (
            "version.json",
            mutate(&|v| v["version"] = 3.into()),
            &["version.json: invalid model: version: 3; this build reads versions 1 to 2"],
        ),
        (
            "missing.json",
            mutate(&|v| {
                v.as_object_mut().expect("object").remove("states");
            }),
            &["missing.json:", "missing field `states`"],
        ),
        (
            "spring.json",
            mutate(&|v| v["states"][1]["spring"][0] = (-1.0).into()),
            &[
                "spring.json:",
                "states[1].spring[0]: -1; expected a positive number",
            ],
        ),
        (
            "nan.json",
            truth
                .to_string()
                .replacen("\"lengthscale\":[10.0]", "\"lengthscale\":[NaN]", 1),
            &["nan.json:", "not a valid model JSON"],
        ),
        (
            "rows.json",
            mutate(&|v| v["transition_matrix"][2] = serde_json::json!([0.5, 0.5, 0.5])),
            &[
                "rows.json:",
                "transition_matrix[2]: sums to 1.5, expected 1",
            ],
        ),
        (
            "shape.json",
            mutate(&|v| v["states"][0]["damper"] = serde_json::json!([1.0, 2.0])),
            &["shape.json:", "states[0].damper: has 2 entries, expected 4"],
        ),
        (
            "square.json",
            mutate(&|v| v["transition_matrix"][0] = serde_json::json!([0.5, 0.5])),
            &[
                "square.json:",
                "transition_matrix[0]: has 2 entries, expected 3",
            ],
        ),
        (
            "pi.json",
            mutate(&|v| v["initial_probs"] = serde_json::json!([0.5, 0.5])),
            &["pi.json:", "initial_probs: has 2 entries, expected 3"],
        ),
        (
            "pi_value.json",
            mutate(&|v| v["initial_probs"] = serde_json::json!([1.5, -0.25, -0.25])),
            &[
                "pi_value.json:",
                "initial_probs[0]: 1.5; expected a probability in [0, 1]",
            ],
        ),
        (
            "priors.json",
            mutate(&|v| {
                v["priors"] = serde_json::json!({"parameters": [
                    {"parameter": "spring", "family": "normal", "location": 0.0, "scale": 1.0}
                ]})
            }),
            &[
                "priors.json:",
                "priors.parameters: states[*].spring[*]: a prior on spring must be log-normal",
            ],
        ),
        (
            "constraints.json",
            mutate(&|v| {
                v["constraints"] =
                    serde_json::json!({"fixed": [{"parameter": "states[5].spring", "value": 1.0}]})
            }),
            &[
                "constraints.json:",
                "constraints: states[5].spring[*]=1: state index 5 is out of range",
            ],
        ),
        (
            "duration.json",
            mutate(&|v| v["states"][2]["duration"] = serde_json::json!({"family": "uniform"})),
            &[
                "duration.json:",
                "states[0].duration: missing; every state or none has a duration",
            ],
        ),
        (
            "family.json",
            mutate(&|v| {
                let s = v["sample_locations"].as_array().map_or(0, Vec::len);
                for st in v["states"].as_array_mut().expect("states") {
                    st["duration"] =
                        serde_json::json!({"family": "poisson", "min": 2, "max": s, "rate": 5});
                }
            }),
            &[
                "family.json:",
                "states[0].duration.family: \"poisson\"; this build reads \"categorical\" and \"uniform\"",
            ],
        ),
        (
            "v1_start.json",
            mutate(&|v| {
                v["version"] = 1.into();
                v["start"] = serde_json::json!({"mean": [[0.0]]});
            }),
            &["v1_start.json:", "start: is not a field of version 1"],
        ),
        (
            "unknown.json",
            mutate(&|v| v["colour"] = "blue".into()),
            &["unknown.json:", "unknown field `colour`"],
        ),
    ];
    for (name, text, expected) in &models {
        assert!(name.ends_with(".json"));
        let f = write(dir, name, text);
        check(segment(&f), expected);
    }
    assert!(truth.to_string().contains("\"lengthscale\":[10.0]"));
    let good_model = write(dir, "good_model.json", truth.to_string());
    let wrong_width = write(
        dir,
        "wide.csv",
        format!("y0,y1,y2\n{}", "1,2,3\n".repeat(40)),
    );
    check(
        vec![
            os("score"),
            p(&good_model),
            p(&wrong_width),
            os("-o"),
            p(&out),
        ],
        &["wide.csv: no column \"y3\""],
    );

    // an output in a folder that does not exist is refused before any work
    let nowhere = dir.join("no/such/folder/model.json");
    let o = hmmlfm()
        .args([os("fit"), p(&good), os("-o"), p(&nowhere)])
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("does not exist"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("fitting"), "{}", stderr(&o));

    // an output that is also an input is refused, and the input is untouched
    let before = std::fs::read(&good).expect("read");
    for args in [
        vec![os("fit"), p(&good), os("-o"), p(&good)],
        vec![
            os("fit"),
            p(&good),
            os("-o"),
            p(&dir.join("noasf/../good.csv")),
        ],
        vec![
            os("segment"),
            p(&good_model),
            p(&data),
            os("-o"),
            p(&good_model),
        ],
        vec![
            os("sample"),
            p(&good_model),
            os("--segments"),
            os("2"),
            os("-o"),
            p(&good_model),
        ],
        vec![
            os("fit"),
            p(&ok_amc),
            os("--joints"),
            os("knee"),
            os("-o"),
            p(&asf),
        ],
    ] {
        let o = hmmlfm().args(&args).output().expect("run");
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let e = stderr(&o);
        assert!(e.contains("the output is also the input"), "{e}");
    }
    assert_eq!(std::fs::read(&good).expect("read"), before);
    assert_eq!(
        std::fs::read_to_string(&good_model).expect("read"),
        truth.to_string()
    );
    assert_eq!(std::fs::read_to_string(&asf).expect("read"), ASF);
}

#[test]
fn scores_are_in_the_units_of_the_files() {
    // The data ×c and the model's input_scale ×c: every score moves by exactly −n ln c, with
    // n the values `score` reports.
    let tmp = tempfile::tempdir().expect("tempdir");
    let model = example("thesis_synthetic_model.json");
    let data = example("synthetic.csv");
    let c = 1000.0_f64;
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).expect("read")).expect("json");
    doc["input_scale"] = serde_json::json!(doc["input_scale"].as_f64().expect("scale") * c);
    let scaled_model = write(tmp.path(), "scaled.json", doc.to_string());
    let text = std::fs::read_to_string(&data).expect("read");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let mut scaled = header.join(",") + "\n";
    for line in lines {
        let cells: Vec<String> = line
            .split(',')
            .zip(&header)
            .map(|(v, h)| {
                if ["sequence", "frame", "state"].contains(h) {
                    v.to_string()
                } else {
                    format!("{:e}", v.parse::<f64>().expect("number") * c)
                }
            })
            .collect();
        scaled += &(cells.join(",") + "\n");
    }
    let scaled_data = write(tmp.path(), "scaled.csv", scaled);
    let score = |m: &Path, d: &Path| {
        let v: serde_json::Value = serde_json::from_str(&run_ok([
            "score".as_ref(),
            m.as_os_str(),
            d.as_os_str(),
            "--format".as_ref(),
            "json".as_ref(),
        ]))
        .expect("json");
        v
    };
    let (a, b) = (score(&model, &data), score(&scaled_model, &scaled_data));
    let seqs = a["sequences"].as_array().expect("sequences");
    for (i, s) in seqs.iter().enumerate() {
        let n = s["values"].as_u64().expect("values") as f64;
        let (la, lb) = (
            s["log_likelihood"].as_f64().expect("ll"),
            b["sequences"][i]["log_likelihood"].as_f64().expect("ll"),
        );
        let want = la - n * c.ln();
        assert!(
            (lb - want).abs() <= 1e-9 * want.abs(),
            "{i}: {lb} vs {want}"
        );
    }
}

#[test]
fn predict_writes_every_frame_as_the_library_does_and_refuses_bad_names() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let m = example("thesis_synthetic_model.json");
    let data = example("synthetic.csv");
    let model = HmmLfm::from_json(&std::fs::read_to_string(&m).expect("model")).expect("model");
    let csv = run_ok([
        "predict".as_ref(),
        m.as_os_str(),
        data.as_os_str(),
        "--missing".as_ref(),
        "y3".as_ref(),
    ]);
    let (header, rows) = read_csv(&csv);
    assert_eq!(
        header,
        [
            "sequence", "frame", "state", "y0_mean", "y0_sd", "y1_mean", "y1_sd", "y2_mean",
            "y2_sd", "y3_mean", "y3_sd"
        ]
    );
    // 6 sequences of 20 segments: 381 frames each
    assert_eq!(rows.len(), 6 * 381);
    // the first sequence, against the library on the same trajectory
    let seqs = lfm_kernel::io::read_inputs(
        std::slice::from_ref(&data),
        &lfm_kernel::io::ReadOptions::default(),
    )
    .expect("read")
    .sequences;
    let p = model
        .predict_outputs(&seqs[0].trajectory, &[3])
        .expect("predict");
    for (f, r) in rows.iter().take(381).enumerate() {
        assert_eq!(r[0], format!("{}#0", data.display()));
        assert_eq!(r[1], f.to_string());
        assert_eq!(r[2], p.states[f].to_string());
        for o in 0..4 {
            assert_eq!(r[3 + 2 * o].parse::<f64>().unwrap(), p.mean_at(f, o));
            assert_eq!(r[4 + 2 * o].parse::<f64>().unwrap(), p.sd_at(f, o));
        }
    }
    // the missing output need not be in the file: the same predictions from its other columns
    let narrow = tmp.path().join("narrow.csv");
    let text = std::fs::read_to_string(&data).expect("data");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let y3 = header.iter().position(|h| *h == "y3").expect("y3 column");
    let cut: String = text
        .lines()
        .map(|l| {
            let mut cells: Vec<&str> = l.split(',').collect();
            cells.remove(y3);
            cells.join(",") + "\n"
        })
        .collect();
    std::fs::write(&narrow, cut).expect("write");
    let o = hmmlfm()
        .args(["predict".as_ref(), m.as_os_str(), narrow.as_os_str()])
        .args(["--missing", "y3"])
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("no learned start"), "{}", stderr(&o));
    let (_, narrow_rows) = read_csv(&String::from_utf8_lossy(&o.stdout));
    assert_eq!(narrow_rows.len(), rows.len());
    for (a, b) in narrow_rows.iter().zip(&rows) {
        assert_eq!(a[1..], b[1..]);
    }
    // JSON by the extension, with the noise-free sd
    let out = tmp.path().join("p.json");
    run_ok([
        "predict".as_ref(),
        m.as_os_str(),
        data.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
    assert_eq!(v["missing"].as_array().map(Vec::len), Some(0));
    let s0 = &v["sequences"][0];
    assert_eq!(s0["mean"].as_array().map(Vec::len), Some(381));
    let (sd, nf) = (
        s0["sd"][5][1].as_f64().unwrap(),
        s0["sd_noise_free"][5][1].as_f64().unwrap(),
    );
    assert!(nf < sd && nf >= 0.0);
    // bad names: exit 2, one line, no output
    let out = tmp.path().join("bad.csv");
    for (flags, expected) in [
        (
            vec!["--missing", "knee"],
            vec!["--missing knee", "not an output", "y0, y1"],
        ),
        (
            vec!["--missing", "y0,y1,y2,y3"],
            vec!["every output", "at least one"],
        ),
        (vec!["--missing", "y1,y1"], vec!["y1", "twice"]),
    ] {
        let mut args: Vec<&std::ffi::OsStr> =
            vec!["predict".as_ref(), m.as_os_str(), data.as_os_str()];
        args.extend(flags.iter().map(std::ffi::OsStr::new));
        args.extend(["-o".as_ref(), out.as_os_str()]);
        bad_input(&args, &out, &expected);
    }
}

#[test]
fn covariance_writes_the_librarys_matrices() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let m = example("thesis_synthetic_model.json");
    let model = HmmLfm::from_json(&std::fs::read_to_string(&m).expect("model")).expect("model");
    let csv = run_ok([
        "covariance".as_ref(),
        m.as_os_str(),
        "--state".as_ref(),
        "1".as_ref(),
        "--conditional".as_ref(),
    ]);
    let (header, rows) = read_csv(&csv);
    assert_eq!(
        header,
        [
            "state",
            "row",
            "row_time",
            "row_output",
            "col",
            "col_time",
            "col_output",
            "value"
        ]
    );
    let c = model.segment_covariance(1, true).expect("covariance");
    assert_eq!(rows.len(), c.dim() * c.dim());
    for r in &rows {
        let (i, j): (usize, usize) = (r[1].parse().unwrap(), r[4].parse().unwrap());
        assert_eq!(r[0], "1");
        assert_eq!(r[7].parse::<f64>().unwrap(), c.at(i, j));
        assert_eq!(r[2].parse::<f64>().unwrap(), c.times[i]);
        assert_eq!(r[6], format!("y{}", c.outputs[j]));
    }
    // every state as correlations in JSON
    let out = tmp.path().join("c.json");
    run_ok([
        "covariance".as_ref(),
        m.as_os_str(),
        "--correlation".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
    assert_eq!(v["states"].as_array().map(Vec::len), Some(3));
    let m2 = v["states"][2]["matrix"].as_array().expect("matrix");
    assert_eq!(m2.len(), 80);
    assert_eq!(m2[7][7].as_f64(), Some(1.0));
    let out = tmp.path().join("bad.csv");
    bad_input(
        &[
            "covariance".as_ref(),
            m.as_os_str(),
            "--state".as_ref(),
            "3".as_ref(),
            "-o".as_ref(),
            out.as_os_str(),
        ],
        &out,
        &["--state 3", "3 states"],
    );
}

#[test]
fn classify_picks_the_generating_model_and_reports_the_confusion() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let orig = example("thesis_synthetic_model.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&orig).expect("model")).expect("json");
    for st in json["states"].as_array_mut().expect("states") {
        for b in st["spring"].as_array_mut().expect("spring") {
            *b = serde_json::json!(b.as_f64().expect("spring") * 4.0);
        }
    }
    let stiff = tmp.path().join("stiff.json");
    std::fs::write(&stiff, json.to_string()).expect("write");
    let mut data = Vec::new();
    for (name, model) in [("orig", &orig), ("stiff", &stiff)] {
        let out = tmp.path().join(format!("{name}.csv"));
        run_ok([
            "sample".as_ref(),
            model.as_os_str(),
            "--segments".as_ref(),
            "6".as_ref(),
            "--sequences".as_ref(),
            "4".as_ref(),
            "--seed".as_ref(),
            "3".as_ref(),
            "-o".as_ref(),
            out.as_os_str(),
        ]);
        data.push(out);
    }
    let labels = tmp.path().join("labels.csv");
    let mut text = String::from("sequence,label\n");
    for (f, name) in data.iter().zip(["orig", "stiff"]) {
        for i in 0..4 {
            text.push_str(&format!("{}#{i},{name}\n", f.display()));
        }
    }
    std::fs::write(&labels, &text).expect("labels");
    let out = tmp.path().join("classes.json");
    let model_flag = |name: &str, p: &Path| format!("{name}={}", p.display());
    let (mo, ms) = (model_flag("orig", &orig), model_flag("stiff", &stiff));
    let o = hmmlfm()
        .args(["classify", "--model", &mo, "--model", &ms])
        .args(&data)
        .arg("--labels")
        .arg(&labels)
        .arg("-o")
        .arg(&out)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("accuracy 8 of 8"), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
    assert_eq!(v["models"], serde_json::json!(["orig", "stiff"]));
    assert_eq!(v["accuracy"].as_f64(), Some(1.0));
    assert_eq!(
        v["confusion"]["counts"],
        serde_json::json!([[4, 0], [0, 4]])
    );
    let results = v["results"].as_array().expect("results");
    assert_eq!(results.len(), 8);
    // the likelihoods are what `score` reports
    let scores = run_ok([
        "score".as_ref(),
        stiff.as_os_str(),
        data[1].as_os_str(),
        "--format".as_ref(),
        "json".as_ref(),
    ]);
    let scores: serde_json::Value = serde_json::from_str(&scores).expect("json");
    for i in 0..4 {
        let r = &results[4 + i];
        assert_eq!(r["label"], "stiff");
        assert_eq!(r["true_label"], "stiff");
        assert_eq!(
            r["log_likelihood"]["stiff"].as_f64(),
            scores["sequences"][i]["log_likelihood"].as_f64()
        );
        let p: f64 = ["orig", "stiff"]
            .iter()
            .map(|n| r["posterior"][n].as_f64().expect("p"))
            .sum();
        assert!((p - 1.0).abs() < 1e-12);
    }
    // bad input: exit 2, one line, no output
    let bad = tmp.path().join("bad.csv");
    let joint = tmp.path().join("joint.json");
    json["first_point"] = serde_json::json!("joint");
    std::fs::write(&joint, json.to_string()).expect("write");
    let mj = model_flag("joint", &joint);
    let wrong_labels = tmp.path().join("wrong.csv");
    std::fs::write(&wrong_labels, "sequence,label\nnowhere.csv,orig\n").expect("write");
    let missing = format!("x={}", tmp.path().join("none.json").display());
    let d0 = data[0].as_os_str();
    let cases: Vec<(Vec<&std::ffi::OsStr>, Vec<&str>)> = vec![
        (
            vec![
                "--model".as_ref(),
                mo.as_ref(),
                "--model".as_ref(),
                mo.as_ref(),
                d0,
            ],
            vec!["--model orig", "twice"],
        ),
        (
            vec![
                "--model".as_ref(),
                mo.as_ref(),
                "--model".as_ref(),
                mj.as_ref(),
                d0,
            ],
            vec!["--model joint", "first-point mode"],
        ),
        (
            vec![
                "--model".as_ref(),
                mo.as_ref(),
                "--model".as_ref(),
                missing.as_ref(),
                d0,
            ],
            vec!["none.json"],
        ),
        (
            vec![
                "--model".as_ref(),
                mo.as_ref(),
                "--model".as_ref(),
                ms.as_ref(),
                d0,
                "--labels".as_ref(),
                wrong_labels.as_os_str(),
            ],
            vec![
                "wrong.csv",
                "line 2",
                "nowhere.csv",
                "not one of the inputs",
            ],
        ),
        (
            vec![
                "--model".as_ref(),
                mo.as_ref(),
                "--model".as_ref(),
                ms.as_ref(),
                d0,
                "--class-prior".as_ref(),
                "orig=0.5".as_ref(),
            ],
            vec!["--class-prior", "no prior for stiff"],
        ),
    ];
    for (flags, expected) in cases {
        let mut args: Vec<&std::ffi::OsStr> = vec!["classify".as_ref()];
        args.extend(flags);
        args.extend(["-o".as_ref(), bad.as_os_str()]);
        bad_input(&args, &bad, &expected);
    }
}

#[test]
fn completions_load_in_bash_and_the_manual_page_renders() {
    for shell in ["bash", "zsh", "fish", "powershell", "elvish"] {
        let out = run_ok(["completions", shell]);
        assert!(
            out.contains("hmmlfm") && out.contains("classify"),
            "{shell}"
        );
    }
    let bin = env!("CARGO_BIN_EXE_hmmlfm");
    let o = std::process::Command::new("bash")
        .arg("-c")
        .arg(format!(
            "source <('{bin}' completions bash) && complete -p hmmlfm"
        ))
        .output()
        .expect("bash");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("-F _hmmlfm hmmlfm"));
    let page = run_ok(["man"]);
    assert!(
        page.contains(".TH hmmlfm 1"),
        "{}",
        &page[..200.min(page.len())]
    );
    assert!(page.contains("classify") && page.contains("predict"));
    let tmp = tempfile::tempdir().expect("tempdir");
    let file = tmp.path().join("hmmlfm.1");
    std::fs::write(&file, &page).expect("write");
    match std::process::Command::new("man")
        .arg("-l")
        .arg(&file)
        .env("MANPAGER", "cat")
        .env("PAGER", "cat")
        .output()
    {
        Ok(o) => {
            assert!(o.status.success(), "man -l: {}", stderr(&o));
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(
                text.contains("SYNOPSIS") && text.contains("hmmlfm"),
                "{text}"
            );
        }
        Err(e) => eprintln!("skipped `man -l` (no man on this machine: {e})"),
    }
}

#[test]
fn negative_numbers_are_values_with_their_own_message() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = example("synthetic.csv");
    let out = tmp.path().join("m.json");
    for (flag, value, expected) in [
        ("--tol", "-1", "expected a positive number"),
        ("--max-iter", "-3", "expected a whole number >= 0"),
        ("--seed", "-1", "expected a whole number from 0"),
        (
            "--times",
            "-1:2",
            "expected FIRST:LAST with 0 <= FIRST < LAST",
        ),
        ("--pseudo-count", "-0.5", "expected a number >= 0"),
    ] {
        let o = hmmlfm()
            .args([
                "fit".as_ref(),
                data.as_os_str(),
                flag.as_ref(),
                value.as_ref(),
            ])
            .arg("-o")
            .arg(&out)
            .output()
            .expect("run");
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}: {err}");
        assert!(err.contains(expected), "{flag} {value}: {err}");
        assert!(
            !err.contains("to pass"),
            "{flag} {value}: clap's tip: {err}"
        );
        assert!(!out.exists());
    }
}

#[test]
fn the_bundled_walking_data_is_what_the_readers_read_from_the_amc_files() {
    use lfm_kernel::io::{ReadOptions, read_inputs};
    let dir = example("cmu07");
    let joints: Vec<String> = ["ltibia.rx", "rtibia.rx", "lradius.rx", "rradius.rx"]
        .map(String::from)
        .to_vec();
    let csv = read_inputs(&[dir.join("walking.csv")], &ReadOptions::default()).expect("csv");
    assert_eq!(csv.outputs, joints);
    let names: Vec<String> = csv
        .sequences
        .iter()
        .map(|s| s.name.rsplit('#').next().expect("name").to_string())
        .collect();
    assert_eq!(
        names,
        [
            "07_01", "07_02", "07_03", "07_06", "07_07", "07_08", "07_09", "07_10", "07_11"
        ]
    );
    let opts = ReadOptions {
        selection: Some(joints.clone()),
        ..ReadOptions::default()
    };
    let amc = read_inputs(&[dir.join("07_01.amc")], &opts).expect("amc");
    assert_eq!(amc.sequences[0].trajectory, csv.sequences[0].trajectory);
    if let Some(shared) = shared_dir() {
        for (name, seq) in names.iter().zip(&csv.sequences) {
            let file = shared.join("data/cmu/07").join(format!("{name}.amc"));
            let a = read_inputs(&[file], &opts).expect("shared amc");
            assert_eq!(a.sequences[0].trajectory, seq.trajectory, "{name}");
        }
    }
}

#[test]
fn select_writes_the_table_and_the_fit_of_the_chosen_point_and_refuses_bad_grids() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = example("synthetic.csv");
    let p = |name: &str| tmp.path().join(name);
    let flags = ["--n-init", "1", "--max-iter", "25", "--seed", "4"];
    let select = |threads: &str, model: &Path, table: &Path, extra: &[&str]| {
        let o = hmmlfm()
            .arg("select")
            .arg(&data)
            .args(["--states", "2:3", "--folds", "2", "--threads", threads])
            .args(flags)
            .args(extra)
            .arg("-o")
            .arg(model)
            .arg("--table")
            .arg(table)
            .output()
            .expect("run");
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    let err = select("2", &p("best.json"), &p("grid.csv"), &[]);
    assert!(
        err.contains("2-fold cross-validation") && err.contains("<- chosen"),
        "{err}"
    );
    assert_eq!(
        err.matches(": fit ").count(),
        5,
        "4 fold fits and the final one: {err}"
    );

    let table = std::fs::read_to_string(p("grid.csv")).expect("table");
    let (header, rows) = read_csv(&table);
    assert_eq!(
        header.join(","),
        "states,forces,heldout_per_frame_mean,heldout_per_frame_sd,fold_1,fold_2,states_used,\
         converged,fits,seconds,chosen"
    );
    assert_eq!(rows.len(), 2);
    let f = |r: &[String], i: usize| r[i].parse::<f64>().expect("number");
    for r in &rows {
        let (a, b) = (f(r, 4), f(r, 5));
        assert!((f(r, 2) - (a + b) / 2.0).abs() < 1e-12, "mean of the folds");
        assert!(
            (f(r, 3) - (a - b).abs() / 2f64.sqrt()).abs() < 1e-12,
            "sample sd"
        );
        assert_eq!(r[8], "2");
    }
    let chosen: Vec<&Vec<String>> = rows.iter().filter(|r| r[10] == "1").collect();
    assert_eq!(chosen.len(), 1);
    let eligible = rows.iter().filter(|r| r[6] == r[0]);
    let best = eligible
        .max_by(|a, b| f(a, 2).total_cmp(&f(b, 2)))
        .expect("an eligible row");
    assert_eq!(
        chosen[0], best,
        "the best mean among the points that used all their states"
    );

    // the written model is `fit` of the chosen point with the same flags
    let k = chosen[0][0].clone();
    let fitted = hmmlfm()
        .arg("fit")
        .arg(&data)
        .args(["--states", &k])
        .args(flags)
        .output()
        .expect("fit");
    assert!(fitted.status.success());
    let best_json = std::fs::read(p("best.json")).expect("model");
    assert_eq!(best_json, fitted.stdout, "select's model is fit's");

    // one thread: the same table apart from the seconds, the same model
    select("1", &p("best1.json"), &p("grid1.csv"), &[]);
    let strip = |t: &str| {
        let (_, rows) = read_csv(t);
        rows.into_iter()
            .map(|mut r| {
                r[9].clear();
                r
            })
            .collect::<Vec<_>>()
    };
    let table1 = std::fs::read_to_string(p("grid1.csv")).expect("table");
    assert_eq!(strip(&table1), strip(&table));
    assert_eq!(std::fs::read(p("best1.json")).expect("model"), best_json);

    // the JSON table carries every fit's result
    select("2", &p("best2.json"), &p("grid.json"), &[]);
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p("grid.json")).expect("json"))
            .expect("json");
    assert_eq!(j["criterion"], "heldout");
    assert_eq!(j["folds"], 2);
    assert_eq!(j["results"].as_array().expect("results").len(), 4);
    assert_eq!(j["chosen"]["states"].to_string(), k);
    assert!(j["final_fit"]["task"]["fold"].is_null());

    // BIC: one fit per point, the smallest BIC among the points that used all their states
    select("2", &p("bic.json"), &p("bic.csv"), &["--criterion", "bic"]);
    let (header, rows) = read_csv(&std::fs::read_to_string(p("bic.csv")).expect("bic"));
    assert_eq!(
        header[2..6].join(","),
        "bic,log_likelihood,free_params,segments"
    );
    let best = rows
        .iter()
        .filter(|r| r[6] == r[0])
        .min_by(|a, b| f(a, 2).total_cmp(&f(b, 2)))
        .expect("eligible");
    assert_eq!(best[10], "1");
    for r in &rows {
        let (bic, ll, k, n) = (f(r, 2), f(r, 3), f(r, 4), f(r, 5));
        assert!(
            (bic - (k * n.ln() - 2.0 * ll)).abs() < 1e-6 * bic.abs(),
            "BIC = k ln N − 2 log L"
        );
    }

    // bad grids and folds: exit 2, one line, nothing written
    let out = p("bad.json");
    let os = |s: &str| std::ffi::OsString::from(s);
    let base = |extra: &[&str]| {
        let mut v = vec![os("select"), data.clone().into_os_string()];
        v.extend(extra.iter().map(|s| os(s)));
        v.push(os("-o"));
        v.push(out.clone().into_os_string());
        v
    };
    let cases: Vec<(Vec<std::ffi::OsString>, Vec<&str>)> = vec![
        (
            base(&["--states", "5:2"]),
            vec!["5:2", "the range is empty"],
        ),
        (base(&["--states", "0:2"]), vec!["--states", ">= 1"]),
        (base(&["--forces", "x"]), vec!["--forces"]),
        (base(&["--folds", "7"]), vec!["--folds 7", "from 2 to 6"]),
        (base(&["--folds", "1"]), vec!["--folds 1", "from 2 to 6"]),
        (base(&["--criterion", "aic"]), vec!["aic", "heldout or bic"]),
        (
            base(&["--table", out.to_str().expect("utf-8")]),
            vec!["--table", "the same file as -o"],
        ),
        (base(&["missing.csv"]), vec!["missing.csv"]),
        (
            base(&["--table", &format!("{}/./bad.json", tmp.path().display())]),
            vec!["--table", "the same file as -o"],
        ),
        (
            base(&["--states", "2:99999"]),
            vec!["--states", "at most 1000"],
        ),
        (
            base(&[
                "--states",
                "2",
                "--forces",
                "1,2",
                "--fix",
                "lengthscale[1]=2",
            ]),
            vec!["select: 2 states x 1 force, fold ", "lengthscale[1]"],
        ),
    ];
    for (args, expected) in cases {
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        bad_input(&refs, &out, &expected);
    }
    // a failed fit is named once, with its own message once
    let o = hmmlfm()
        .arg("select")
        .arg(&data)
        .args([
            "--states",
            "2",
            "--forces",
            "1,2",
            "--fix",
            "lengthscale[1]=2",
            "-o",
        ])
        .arg(&out)
        .output()
        .expect("run");
    let e = stderr(&o);
    let line = e
        .lines()
        .find(|l| l.contains("error:"))
        .expect("an error line");
    assert_eq!(line.matches("lengthscale[1]").count(), 1, "{line}");
    // the table may not overwrite an input
    let refs = base(&["--table", data.to_str().expect("utf-8")]);
    let refs: Vec<&std::ffi::OsStr> = refs.iter().map(|a| a.as_os_str()).collect();
    bad_input(&refs, &out, &["--table", "refusing to overwrite an input"]);
    assert!(example("synthetic.csv").metadata().expect("input").len() > 0);
}

#[test]
fn asf_is_given_once_for_all_or_once_per_amc_file_in_order() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (a_dir, b_dir) = (tmp.path().join("a"), tmp.path().join("b"));
    std::fs::create_dir_all(&a_dir).expect("mkdir");
    std::fs::create_dir_all(&b_dir).expect("mkdir");
    // skeleton B has no hip; b.amc has no hip lines, so each file reads only with its own
    let with_hip = write(tmp.path(), "with_hip.asf", ASF);
    let no_hip_asf = ASF
        .replace(
            "  begin\n     id 2\n     name hip\n     dof ry rz\n     limits (-20.0 10.0)\n            (0.0 20.0)\n  end\n",
            "",
        )
        .replace("root knee hip", "root knee");
    let no_hip = write(tmp.path(), "no_hip.asf", no_hip_asf);
    let a = write(&a_dir, "a.amc", amc_text(40, |_, _| None));
    let b = write(
        &b_dir,
        "b.amc",
        amc_text(40, |_, l| l.starts_with("hip").then(String::new)),
    );
    let out = tmp.path().join("m.json");
    let fit = |asfs: &[&Path]| {
        let mut c = hmmlfm();
        c.arg("fit").arg(&a).arg(&b);
        for s in asfs {
            c.arg("--asf").arg(s);
        }
        c.args([
            "--joints",
            "knee",
            "--n-init",
            "1",
            "--max-iter",
            "2",
            "--states",
            "1",
        ])
        .arg("-o")
        .arg(&out)
        .output()
        .expect("run")
    };
    let o = fit(&[&with_hip, &no_hip]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.exists());
    std::fs::remove_file(&out).expect("rm");
    // swapped: a.amc read with the skeleton without hip fails, naming the file
    let o = fit(&[&no_hip, &with_hip]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("a.amc"), "{}", stderr(&o));
    // one for all: b.amc lacks the hip of the one given
    let o = fit(&[&with_hip]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("b.amc") && stderr(&o).contains("hip"),
        "{}",
        stderr(&o)
    );
    // neither once nor once per AMC file
    let o = fit(&[&with_hip, &no_hip, &with_hip]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("--asf is given 3 times for 2 AMC files"), "{e}");
    assert_eq!(e.lines().filter(|l| l.contains("error:")).count(), 1, "{e}");
    assert!(!out.exists());
}

/// A PNG's size and pixels (RGB or RGBA, 8 bits).
fn decode_png(bytes: &[u8]) -> (u32, u32, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("a frame");
    let channels = info.color_type.samples();
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    let pixels = buf[..info.buffer_size()]
        .chunks(channels)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    (info.width, info.height, pixels)
}

#[test]
fn plot_draws_every_figure_as_svg_and_png_and_refuses_bad_requests() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let model = example("thesis_synthetic_model.json");
    let data = example("synthetic.csv");
    let fitted = tmp.path().join("fitted.json");
    run_ok([
        "fit".as_ref(),
        data.as_os_str(),
        "--n-init".as_ref(),
        "1".as_ref(),
        "--max-iter".as_ref(),
        "5".as_ref(),
        "-o".as_ref(),
        fitted.as_os_str(),
    ]);
    let m = model.to_str().expect("utf-8");
    let d = data.to_str().expect("utf-8");
    let f = fitted.to_str().expect("utf-8");
    let kinds: Vec<(&str, Vec<&str>, Vec<&str>)> = vec![
        (
            "segmentation",
            vec!["segmentation", m, d, "--sequence", "2"],
            vec!["state 0", "state 2", "y3", "frame"],
        ),
        (
            "missing",
            vec!["missing", m, d, "--missing", "y3"],
            vec!["y3 predicted from the other outputs", "true value"],
        ),
        (
            "covariance",
            vec!["covariance", m, "--conditional", "--correlation"],
            vec!["state 0", "state 2", "Correlation"],
        ),
        (
            "fit",
            vec!["fit", f],
            vec!["EM iteration", "log-likelihood (data units)"],
        ),
    ];
    for (name, args, texts) in &kinds {
        for ext in ["svg", "png"] {
            let out = tmp.path().join(format!("{name}.{ext}"));
            let mut all = vec!["plot"];
            all.extend(args.iter().copied());
            all.extend(["-o", out.to_str().expect("utf-8"), "--width", "800"]);
            run_ok(&all);
            let bytes = std::fs::read(&out).expect("figure");
            if ext == "svg" {
                let text = String::from_utf8(bytes).expect("utf-8 SVG");
                assert!(
                    text.contains("<svg") && text.trim_end().ends_with("</svg>"),
                    "{name}"
                );
                assert!(
                    text.contains("width=\"800\""),
                    "{name}: the requested width"
                );
                for t in texts {
                    assert!(
                        text.contains(&t.replace('&', "&amp;")),
                        "{name}.svg lacks {t:?}"
                    );
                }
            } else {
                let (w, h, pixels) = decode_png(&bytes);
                assert_eq!(w, 800, "{name}");
                assert!(h > 100, "{name}");
                let white = pixels.iter().filter(|p| **p == [255, 255, 255]).count();
                assert!(white < pixels.len() * 99 / 100, "{name}.png is blank");
                // dark text pixels: the embedded font drew the labels
                assert!(
                    pixels.iter().filter(|p| p.iter().all(|&c| c < 60)).count() > 200,
                    "{name}: no text"
                );
                if *name == "segmentation" {
                    // every state's colour (Okabe–Ito blue, orange, green) is drawn
                    for c in [[0, 114, 178], [230, 159, 0], [0, 158, 115]] {
                        assert!(
                            pixels.contains(&c),
                            "segmentation.png lacks the colour {c:?}"
                        );
                    }
                }
            }
        }
    }
    // one rendering is byte-for-byte reproducible
    let again = tmp.path().join("again.png");
    run_ok([
        "plot",
        "segmentation",
        m,
        d,
        "--sequence",
        "2",
        "-o",
        again.to_str().expect("utf-8"),
        "--width",
        "800",
    ]);
    assert_eq!(
        std::fs::read(&again).expect("png"),
        std::fs::read(tmp.path().join("segmentation.png")).expect("png")
    );

    let out = tmp.path().join("bad.svg");
    let o = out.to_str().expect("utf-8");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["plot", "missing", m, d, "--missing", "y9", "-o", o],
            vec!["--missing y9", "not an output"],
        ),
        (
            vec!["plot", "missing", m, d, "--missing", "y0,y1,y2,y3", "-o", o],
            vec!["every output"],
        ),
        (
            vec!["plot", "missing", m, d, "-o", o],
            vec!["needs --missing"],
        ),
        (
            vec!["plot", "covariance", m, "--state", "3", "-o", o],
            vec!["--state 3", "3 states"],
        ),
        (
            vec!["plot", "segmentation", m, d, "--sequence", "9", "-o", o],
            vec!["--sequence 9", "its sequences: 0, 1"],
        ),
        (vec!["plot", "fit", m, "-o", o], vec!["no fit record"]),
        (
            vec!["plot", "fit", f, "-o", d],
            vec!["expected a file name ending in .svg or .png"],
        ),
        (
            vec!["plot", "fit", f, "-o", f],
            vec!["expected a file name ending in .svg or .png"],
        ),
        (
            vec!["plot", "fit", f, "-o", o, "--width", "10"],
            vec!["--width 10", "300 to 20000"],
        ),
        (
            vec!["plot", "fit", f, "-o", o, "--height", "5"],
            vec!["--height 5", "200 to 20000"],
        ),
    ];
    for (args, expected) in cases {
        let args: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
        bad_input(&args, &out, &expected);
    }
    assert!(fitted.exists() && data.exists());
}

/// `splitmix64`: a deterministic stand-in for a random number generator.
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Missing values (issue 12): a tenth of the bundled walking recording's values deleted at
/// random, as empty cells and `NaN`. `fit`, `segment`, `score`, `predict` and `plot` run on it;
/// the same model's Viterbi path on the holed recording agrees with its path on the complete
/// one on at least 95 % of the segments; infinity and an output with no value stay errors.
#[test]
fn a_recording_with_a_tenth_of_its_values_missing_is_segmented_as_the_complete_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let full = example("cmu07/walking.csv");
    let text = std::fs::read_to_string(&full).expect("read walking.csv");
    let (mut cells, mut deleted) = (0usize, 0usize);
    let mut holed = String::new();
    for (i, line) in text.lines().enumerate() {
        if i == 0 {
            holed.push_str(line);
        } else {
            let row: Vec<String> = line
                .split(',')
                .enumerate()
                .map(|(j, c)| {
                    if j < 2 {
                        return c.to_string();
                    }
                    cells += 1;
                    let h = splitmix((i * 16 + j) as u64);
                    if h.is_multiple_of(10) {
                        deleted += 1;
                        if h.is_multiple_of(20) { "NaN" } else { "" }.to_string()
                    } else {
                        c.to_string()
                    }
                })
                .collect();
            holed.push_str(&row.join(","));
        }
        holed.push('\n');
    }
    let share = deleted as f64 / cells as f64;
    assert!((0.08..0.12).contains(&share), "{share}");
    let holed = write(d, "holed.csv", holed);
    let model = d.join("walking.json");
    run_ok([
        "fit".as_ref(),
        full.as_os_str(),
        "-o".as_ref(),
        model.as_os_str(),
    ]);
    let segment = |file: &Path| -> Vec<(String, Vec<usize>)> {
        let csv = run_ok([
            "segment".as_ref(),
            model.as_os_str(),
            file.as_os_str(),
            "-o".as_ref(),
            "-".as_ref(),
        ]);
        states_by_sequence(&csv)
    };
    let (a, b) = (segment(&full), segment(&holed));
    let (mut same, mut total) = (0, 0);
    for ((_, x), (_, y)) in a.iter().zip(&b) {
        assert_eq!(x.len(), y.len());
        same += x.iter().zip(y).filter(|(p, q)| p == q).count();
        total += x.len();
    }
    let agreement = same as f64 / total as f64;
    eprintln!("{deleted} of {cells} values deleted; segments agree {agreement:.4}");
    assert!(agreement >= 0.95, "{agreement}");

    // a short fit on the holed data reports its missing values
    let out = run([
        "fit".as_ref(),
        holed.as_os_str(),
        "--n-init".as_ref(),
        "1".as_ref(),
        "--max-iter".as_ref(),
        "5".as_ref(),
        "-o".as_ref(),
        d.join("holed.json").as_os_str(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains(&format!("{deleted} missing values (")),
        "{err}"
    );
    let score = run_ok([
        "score".as_ref(),
        model.as_os_str(),
        holed.as_os_str(),
        "-o".as_ref(),
        "-".as_ref(),
    ]);
    assert!(!score.contains("NaN") && !score.contains("nan"), "{score}");
    let predicted = run_ok([
        "predict".as_ref(),
        model.as_os_str(),
        holed.as_os_str(),
        "-o".as_ref(),
        "-".as_ref(),
    ]);
    let (header, rows) = read_csv(&predicted);
    assert!(header.iter().any(|h| h == "ltibia.rx_mean"));
    for r in &rows {
        for v in &r[3..] {
            let x: f64 = v.parse().expect("number");
            assert!(x.is_finite(), "{r:?}");
        }
    }
    let svg = d.join("holed.svg");
    run_ok([
        "plot".as_ref(),
        "segmentation".as_ref(),
        model.as_os_str(),
        holed.as_os_str(),
        "-o".as_ref(),
        svg.as_os_str(),
    ]);
    let svg = std::fs::read_to_string(&svg).expect("svg");
    assert!(svg.starts_with("<svg") && !svg.contains("NaN"));

    // still errors: infinity, and an output with no value at all
    let bad = write(d, "inf.csv", "a,b\n1,2\n3,inf\n");
    let out = run(["fit".as_ref(), bad.as_os_str()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("inf.csv:3: column \"b\": inf is not a finite number"));
    let rows: String = (0..40).map(|i| format!("{},\n", i as f64 * 0.1)).collect();
    let empty = write(d, "empty_b.csv", format!("a,b\n{rows}"));
    let out = run(["fit".as_ref(), empty.as_os_str()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("output b has no observed value"),
        "{}",
        stderr(&out)
    );
}

/// Variable-length segments (issue 15): `fit --segment-len MIN:MAX` writes a model with
/// durations; `segment` reports segments of MIN…MAX frames that share their boundaries (CSV and
/// JSON end frames), `score`, `predict`, `plot segmentation` and `sample` work, and what
/// needs fixed lengths says so.
#[test]
fn variable_length_segments_from_the_command_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let data = example("synthetic.csv");
    let model = d.join("semi.json");
    let fit = |data: &Path, iterations: &str, model: &Path| {
        run([
            "fit".as_ref(),
            data.as_os_str(),
            "--segment-len".as_ref(),
            "10:30".as_ref(),
            "--times".as_ref(),
            "0.1:7.73".as_ref(),
            "--n-init".as_ref(),
            "1".as_ref(),
            "--max-iter".as_ref(),
            iterations.as_ref(),
            "-o".as_ref(),
            model.as_os_str(),
        ])
    };
    let out = fit(&data, "8", &model);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("in segments of 10-30 frames"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).expect("model")).expect("json");
    assert_eq!(json["states"][0]["duration"]["family"], "categorical");
    assert_eq!(json["sample_locations"].as_array().map(Vec::len), Some(30));
    let csv = run_ok([
        "segment".as_ref(),
        model.as_os_str(),
        data.as_os_str(),
        "-o".as_ref(),
        "-".as_ref(),
    ]);
    let (header, rows) = read_csv(&csv);
    let col = |n: &str| header.iter().position(|h| h == n).expect(n);
    let (cs, cb, ce) = (col("sequence"), col("start_frame"), col("end_frame"));
    let mut prev: Option<(String, usize)> = None;
    for r in &rows {
        let (b, e): (usize, usize) = (r[cb].parse().unwrap(), r[ce].parse().unwrap());
        assert!((10..=30).contains(&(e + 1 - b)), "{r:?}");
        match &prev {
            Some((s, end)) if *s == r[cs] => assert_eq!(b, *end),
            _ => assert_eq!(b, 0),
        }
        prev = Some((r[cs].clone(), e));
    }
    let j = run_ok([
        "segment".as_ref(),
        model.as_os_str(),
        data.as_os_str(),
        "--format".as_ref(),
        "json".as_ref(),
    ]);
    let j: serde_json::Value = serde_json::from_str(&j).expect("json");
    assert!(j["sequences"][0]["end_frames"].as_array().is_some());
    run_ok(["score".as_ref(), model.as_os_str(), data.as_os_str()]);
    // predictions follow the segmentation: every frame up to the last segment's end, the
    // state of the segment holding it (a shared frame the later one's)
    let pred = run_ok([
        "predict".as_ref(),
        model.as_os_str(),
        data.as_os_str(),
        "-o".as_ref(),
        "-".as_ref(),
    ]);
    let (ph, prow) = read_csv(&pred);
    let pcol = |n: &str| ph.iter().position(|h| h == n).expect(n);
    let (ps, pf, pz) = (pcol("sequence"), pcol("frame"), pcol("state"));
    let mut checked = 0;
    for r in &rows {
        let (b, e): (usize, usize) = (r[cb].parse().unwrap(), r[ce].parse().unwrap());
        let frames: Vec<&Vec<String>> = prow
            .iter()
            .filter(|p| p[ps] == r[cs])
            .filter(|p| (b..e).contains(&p[pf].parse::<usize>().unwrap()))
            .collect();
        assert_eq!(frames.len(), e - b, "{r:?}");
        assert!(frames.iter().all(|p| p[pz] == r[col("state")]), "{r:?}");
        checked += frames.len();
    }
    // and each sequence's last frame
    let n_seq = rows
        .iter()
        .map(|r| r[cs].as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert_eq!(checked + n_seq, prow.len());
    let fig = d.join("semi.svg");
    run_ok([
        "plot".as_ref(),
        "segmentation".as_ref(),
        model.as_os_str(),
        data.as_os_str(),
        "-o".as_ref(),
        fig.as_os_str(),
    ]);
    assert!(std::fs::read_to_string(&fig).expect("svg").contains("<svg"));
    // missing values and outputs: a holed copy of the data fits, segments and predicts
    let text = std::fs::read_to_string(&data).expect("data");
    let holed: String = text
        .lines()
        .enumerate()
        .map(|(i, line)| {
            let mut cells: Vec<&str> = line.split(',').collect();
            if i > 0 && i % 7 == 3 {
                let j = 3 + i % (cells.len() - 3);
                cells[j] = "";
            }
            cells.join(",") + "\n"
        })
        .collect();
    let holed_csv = d.join("holed.csv");
    std::fs::write(&holed_csv, holed).expect("write");
    let holed_model = d.join("holed.json");
    let out = fit(&holed_csv, "3", &holed_model);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("missing"), "{}", stderr(&out));
    run_ok([
        "segment".as_ref(),
        holed_model.as_os_str(),
        holed_csv.as_os_str(),
    ]);
    let pred = run_ok([
        "predict".as_ref(),
        holed_model.as_os_str(),
        holed_csv.as_os_str(),
        "--missing".as_ref(),
        "y3".as_ref(),
        "-o".as_ref(),
        "-".as_ref(),
    ]);
    let (ph, prow) = read_csv(&pred);
    let sd3 = ph.iter().position(|h| h == "y3_sd").expect("y3_sd");
    assert!(prow.iter().all(|r| r[sd3].parse::<f64>().unwrap() >= 0.0));
    let sample = run_ok([
        "sample".as_ref(),
        model.as_os_str(),
        "--segments".as_ref(),
        "4".as_ref(),
    ]);
    let (_, srows) = read_csv(&sample);
    assert!(
        (4 * 9 + 1..=4 * 29 + 1).contains(&srows.len()),
        "{}",
        srows.len()
    );
    for (args, want) in [
        (
            vec!["segment", "M", "D", "--posteriors"],
            "posteriors need fixed-length",
        ),
        (
            vec!["fit", "D", "--segment-len", "30:10"],
            "--segment-len 30:10",
        ),
        (
            vec![
                "fit",
                "D",
                "--segment-len",
                "10:30",
                "--first-point",
                "joint",
            ],
            "condition with variable-length segments",
        ),
        (
            vec!["fit", "D", "--segment-len", "10:x"],
            "expected S or MIN:MAX",
        ),
        (
            vec!["fit", "D", "--segment-len", "10:100000"],
            "--segment-len 10:100000: no sequence holds a segment of 100000 frames",
        ),
    ] {
        let args: Vec<std::ffi::OsString> = args
            .iter()
            .map(|a| match *a {
                "M" => model.clone().into_os_string(),
                "D" => data.clone().into_os_string(),
                other => other.into(),
            })
            .collect();
        let out = run(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(want), "{args:?}: {}", stderr(&out));
    }
}

/// Variable-length fits screen their restarts: the best two at their first evaluation run
/// `--screen-iter` EM iterations, then only the best goes on, and the restart lines and the
/// summary say which were screened out; with
/// `--screen-iter` at `--max-iter` every restart runs to the end.
#[test]
fn variable_length_restarts_are_screened() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = example("synthetic.csv");
    let fit = |screen: &str| {
        let model = dir.path().join(format!("screen{screen}.json"));
        let out = run([
            "fit".as_ref(),
            data.as_os_str(),
            "--segment-len".as_ref(),
            "10:30".as_ref(),
            "--times".as_ref(),
            "0.1:7.73".as_ref(),
            "--n-init".as_ref(),
            "3".as_ref(),
            "--max-iter".as_ref(),
            "6".as_ref(),
            "--tol".as_ref(),
            "1e-12".as_ref(),
            "--screen-iter".as_ref(),
            screen.as_ref(),
            "-o".as_ref(),
            model.as_os_str(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        stderr(&out)
    };
    let err = fit("2");
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("hmmlfm: restart "))
        .collect();
    assert_eq!(lines.len(), 3, "{err}");
    // the best two at their first evaluation ran the screening iterations, the third none
    for n in [0, 2] {
        let screened = lines
            .iter()
            .filter(|l| {
                l.contains(&format!(
                    ", {n} iterations, screened out (another restart went on)"
                ))
            })
            .count();
        assert_eq!(screened, 1, "{err}");
    }
    let kept: Vec<&&str> = lines.iter().filter(|l| l.ends_with(", kept")).collect();
    assert_eq!(kept.len(), 1, "{err}");
    assert!(
        kept[0].contains(", 6 iterations, reached --max-iter"),
        "{err}"
    );
    assert!(
        err.contains(
            "2 of the 3 restarts screened out, at their first evaluation or after 2 iterations \
             (--screen-iter)"
        ),
        "{err}"
    );
    let err = fit("6");
    assert!(!err.contains("screened"), "{err}");
    let done = err
        .lines()
        .filter(|l| l.contains("hmmlfm: restart ") && l.contains(", 6 iterations, "))
        .count();
    assert_eq!(done, 3, "{err}");
}
